#!/usr/bin/env python3
"""The generalist checkpoint against ``nearest`` on held-out seeds: paired 95 % intervals.

    python tools/generalist_eval.py --checkpoint agents/checkpoints/dtppo-general.pt \\
        --seeds 93001-93010 --out runs/generalist-eval

For each condition (scenario, horizon T, fleet M, station) every seed is run once with
``nearest``, once with the generalist (and with ``--teacher``, its teacher rule
:class:`agents.generalist.ClusterTeacher`), and the table gives each one's mean completion,
the paired difference against nearest with its 95 % t interval over the seeds, and charges
per robot-day (a robot-day: 1440 slots of 60 s of one robot). Fleet sizes other than the
scenario's scale the routine rate with M (chi x M / M0), so the load stays what the scenario
makes it. ``unseen_*`` conditions are stations the generalist never trained on (see
``agents.generalist``). One process, one torch thread; progress on stderr, the table
(Markdown) and the raw runs (JSON) in ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agents.evaluate import parse_seeds, run_seed  # noqa: E402
from agents.generalist import MOVINGAI, ClusterTeacher  # noqa: E402
from agents.learned_policy import LearnedPolicy  # noqa: E402
from desim.policy import make_policy  # noqa: E402
from desim.scenario import Scenario, load_scenario, with_overrides  # noqa: E402
from desim.station import build_station  # noqa: E402
from desim.stats import mean_ci  # noqa: E402


def condition(name: str, horizon: int, robots: int | None) -> Scenario:
    """The scenario of a condition: a shipped name, or ``unseen_complex`` (gas_station_heavy's
    robots and tasks on gas_station_complex's yard) / ``unseen_map:FILE`` (pathfinding_heavy's
    on a MovingAI map of tests/data/movingai)."""
    if name == "unseen_complex":
        sc = with_overrides(
            load_scenario("gas_station_heavy"), **{"station.layout": "gas_station_complex.txt"}
        )
    elif name.startswith("unseen_map:"):
        path = MOVINGAI / name.split(":", 1)[1]
        sc = with_overrides(load_scenario("pathfinding_heavy"), **{"station.map": str(path)})
    else:
        sc = load_scenario(name)
    changes: dict = {"horizon.horizon_slots": horizon}
    if robots is not None and robots != sc.robots.count:
        changes["robots.count"] = robots
        changes["tasks.routine_rate_per_min"] = (
            sc.tasks.routine_rate_per_min * robots / sc.robots.count
        )
    return with_overrides(sc, **changes)


#: cheap conditions first (T = 300), the stations never trained on, then the 24-hour runs
DEFAULT_CONDITIONS = (
    [(s, 300, m) for s in ("gas_station_heavy", "pathfinding_heavy") for m in (2, 4, 8, 12)]
    + [
        ("unseen_complex", 300, 4),
        ("unseen_map:room-32-32-4.map", 300, 4),
        ("unseen_map:Berlin_1_256.map", 300, 4),
    ]
    + [(s, 1440, m) for s in ("gas_station_heavy", "pathfinding_heavy") for m in (2, 4, 8, 12)]
)


def summarise(label: str, runs: dict[str, list[dict]]) -> dict:
    """The table row of one condition (``label`` "NAME T=.. M=..") from its runs."""
    horizon = int(label.split(" T=")[1].split()[0])
    robots = int(label.split(" M=")[1])
    comp = {k: np.array([r["completion_pct"] for r in v]) for k, v in runs.items()}
    days = robots * horizon / 1440.0
    row: dict = {"condition": label}
    for name in runs:
        row[name] = float(comp[name].mean())
        row[f"{name}_charges_per_robot_day"] = float(
            np.mean([r["charges"] for r in runs[name]]) / days
        )
        if name != "nearest":
            mean, half = mean_ci(list(comp[name] - comp["nearest"]))
            row[f"{name}_vs_nearest"] = (float(mean), float(half))
    if "own" in runs:
        mean, half = mean_ci(list(comp["generalist"] - comp["own"]))
        row["generalist_vs_own"] = (float(mean), float(half))
    return row


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=str(REPO / "agents/checkpoints/dtppo-general.pt"))
    p.add_argument("--seeds", default="93001-93010")
    p.add_argument("--out", default="runs/generalist-eval")
    p.add_argument("--teacher", action="store_true", help="also run the teacher rule")
    p.add_argument(
        "--shipped", action="store_true", help="also run the scenario's own dtppo checkpoint"
    )
    p.add_argument("--only", default="", help="comma-separated condition indices (default: all)")
    p.add_argument(
        "--merge",
        nargs="+",
        default=None,
        metavar="DIR",
        help="only rebuild the table of --out from these runs' runs.json, in the default order",
    )
    a = p.parse_args()
    torch.set_num_threads(1)
    seeds = parse_seeds(a.seeds)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.merge:
        found = {}
        for folder in a.merge:
            for entry in json.loads((Path(folder) / "runs.json").read_text()):
                found[entry["condition"]] = entry
        order = [f"{n} T={t} M={condition(n, t, m).robots.count}" for n, t, m in DEFAULT_CONDITIONS]
        raw = [found[c] for c in order if c in found]
        (out / "runs.json").write_text(json.dumps(raw, indent=1))
        _table(out / "table.md", [summarise(e["condition"], e["runs"]) for e in raw], a, seeds)
        return 0
    conds = DEFAULT_CONDITIONS
    if a.only:
        conds = [conds[int(i)] for i in a.only.split(",")]
    rows, raw = [], []
    t0 = time.perf_counter()
    for name, horizon, robots in conds:
        sc = condition(name, horizon, robots)
        station = build_station(sc)
        policies = {
            "nearest": make_policy("nearest", sc),
            "generalist": LearnedPolicy(a.checkpoint, sc),
        }
        if a.teacher:
            policies["teacher"] = ClusterTeacher(sc)
        own = REPO / "agents" / "checkpoints" / f"dtppo-{name}.pt"
        if a.shipped and own.is_file() and robots == 4:  # its own fleet size
            policies["own"] = LearnedPolicy(own, sc)
        runs: dict[str, list[dict]] = {k: [] for k in policies}
        for seed in seeds:
            for label, pol in policies.items():
                m = run_seed(sc, pol, seed, station=station).metrics()
                runs[label].append(
                    {"seed": seed, "completion_pct": m.completion_pct, "charges": m.charges}
                )
        row = summarise(f"{name} T={horizon} M={sc.robots.count}", runs)
        rows.append(row)
        raw.append({"condition": row["condition"], "runs": runs})
        print(
            f"{row['condition']}: {json.dumps(row)} ({time.perf_counter() - t0:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        (out / "runs.json").write_text(json.dumps(raw, indent=1))
        _table(out / "table.md", rows, a, seeds)
    return 0


def _table(path: Path, rows: list[dict], a, seeds) -> None:
    labels = [k for k in ("generalist", "teacher", "own") if any(k in r for r in rows)]
    head = ["condition", "nearest"] + [x for k in labels for x in (k, f"{k} - nearest [95 % CI]")]
    head += ["charges / robot-day: nearest"] + [k for k in labels]
    if "own" in labels:
        head += ["generalist - own [95 % CI]"]
    lines = [
        f"Checkpoint `{Path(a.checkpoint).name}`, seeds {seeds[0]}-{seeds[-1]} ({len(seeds)}), "
        "completion_pct, paired differences with 95 % t intervals over the seeds. Made by "
        f"`python tools/generalist_eval.py --seeds {a.seeds}{' --teacher' if a.teacher else ''}"
        f"{' --shipped' if a.shipped else ''}`. teacher: the cluster rule it imitates; own: "
        "the scenario's own 8-robot dtppo checkpoint.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = [r["condition"], f"{r['nearest']:.2f}"]
        for k in labels:
            if k not in r:
                cells += ["", ""]
                continue
            mean, half = r[f"{k}_vs_nearest"]
            cells += [f"{r[k]:.2f}", f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}]"]
        cells += [f"{r['nearest_charges_per_robot_day']:.2f}"]
        cells += [f"{r[f'{k}_charges_per_robot_day']:.2f}" if k in r else "" for k in labels]
        if "own" in labels:
            mean, half = r.get("generalist_vs_own", (math.nan, math.nan))
            cells += [f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}]" if "own" in r else ""]
        lines.append("| " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
