"""Allocators on one scenario over held-out seeds, with paired differences against references.

    python tools/heavy_table.py --scenario gas_station_heavy --seeds 100-109 \
        --against greedy,routing --out docs/results/heavy_gas_station.md \
        greedy nearest routing dtppo dtppo-lookahead dtppo-s2=runs/heavy/dtppo-gas_station_heavy-s2/policy.pt

Each entry is a registered allocator, or LABEL=CHECKPOINT (a learned policy from a file). Jobs
(one per allocator and seed) run in ``--workers`` processes. The table gives mean ± 95 % CI
(t distribution over the seeds) of completion, time in system, wait, distance, energy, energy
from chargers and the CPU milliseconds of ``act`` per decision (p50 / p95); then, for every
allocator and reference, the paired difference (allocator - reference, seed by seed) of
completion and of time in system with its 95 % CI. ``--json`` writes the raw runs as well.
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from datetime import date
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from agents.evaluate import HEAVY_METRICS, parse_seeds, run_seed
from desim.scenario import load_scenario
from desim.station import build_station
from desim.stats import mean_ci

COLUMNS = HEAVY_METRICS
PAIRED = (("completion_pct", "completion"), ("time_in_system_min", "time in system"))


class _Timed:
    """A policy whose ``act`` calls are timed in CPU seconds."""

    def __init__(self, policy: Any):
        self.policy = policy
        self.cpu_s: list[float] = []

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def act(self, decision):
        t0 = time.process_time()
        action = self.policy.act(decision)
        self.cpu_s.append(time.process_time() - t0)
        return action


def _policy(what: str, scenario):
    import agents.registry  # noqa: F401 - registers the allocators of agents

    if what.endswith(".pt"):
        from agents.learned_policy import LearnedPolicy

        return LearnedPolicy(what, scenario)
    from desim.policy import make_policy

    return make_policy(what, scenario)


def run_one(job: tuple[str, str, str, int]) -> dict[str, Any]:
    """One allocator on one seed: its metrics and act latencies (ms, CPU time)."""
    import torch

    torch.set_num_threads(1)
    label, what, scenario_name, seed = job
    scenario = load_scenario(scenario_name)
    policy = _Timed(_policy(what, scenario))
    m = run_seed(scenario, policy, seed, station=build_station(scenario)).metrics().as_row()
    lat = np.asarray(policy.cpu_s) * 1e3
    return {
        "label": label,
        "seed": seed,
        **{k: float(m[k]) for k, _, _ in COLUMNS},
        "latency_p50_ms": float(np.percentile(lat, 50)) if lat.size else 0.0,
        "latency_p95_ms": float(np.percentile(lat, 95)) if lat.size else 0.0,
        "decisions": int(m["decisions"]),
    }


def _fmt(values: list[float], decimals: int) -> str:
    mean, half = mean_ci(values)
    if not np.isfinite(half):
        return f"{mean:.{decimals}f} (n = 1)"
    return f"{mean:.{decimals}f} ± {half:.{decimals}f}"


def paired(runs: dict[str, dict[int, dict]], a: str, b: str, key: str) -> tuple[float, float]:
    """Mean and 95 % half-width of (a - b) over the seeds both ran."""
    seeds = sorted(set(runs[a]) & set(runs[b]))
    return mean_ci([runs[a][s][key] - runs[b][s][key] for s in seeds])


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("entries", nargs="*")
    p.add_argument("--scenario", default="gas_station_heavy")
    p.add_argument("--seeds", default="100-109")
    p.add_argument("--against", default="greedy,routing", help="references of the paired table")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", required=True)
    p.add_argument("--json", default=None, help="also write the raw runs here")
    p.add_argument(
        "--load",
        action="append",
        default=[],
        help="runs written by an earlier --json (repeatable): tabulated beside the new ones",
    )
    p.add_argument(
        "--pool",
        action="append",
        default=[],
        metavar="LABEL=A,B,...",
        help="a row whose every seed is the mean of rows A, B, ... (e.g. training seeds)",
    )
    p.add_argument(
        "--labels",
        default=None,
        metavar="A,B,...",
        help="tabulate only these loaded rows (default: every loaded row)",
    )
    a = p.parse_args()
    seeds = parse_seeds(a.seeds)
    entries = [(e.partition("=")[0], e.partition("=")[2] or e) for e in a.entries]
    jobs = [(label, what, a.scenario, s) for label, what in entries for s in seeds]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    loaded = [r for f in a.load for r in json.loads(FsPath(f).read_text(encoding="utf-8"))]
    keep = set(a.labels.split(",")) if a.labels else None
    rows = [r for r in loaded if r["seed"] in seeds and (keep is None or r["label"] in keep)] + rows
    for spec in a.pool:
        label, _, members = spec.partition("=")
        names = members.split(",")
        for seed in seeds:
            mine = [r for r in rows if r["label"] in names and r["seed"] == seed]
            pooled = {k: float(np.mean([r[k] for r in mine])) for k, _, _ in COLUMNS}
            for k in ("latency_p50_ms", "latency_p95_ms"):
                pooled[k] = float(np.median([r[k] for r in mine]))
            rows.append({"label": label, "seed": seed, **pooled})
    runs: dict[str, dict[int, dict]] = {}
    for row in rows:
        runs.setdefault(row["label"], {})[row["seed"]] = row
    labels = list(dict.fromkeys(r["label"] for r in rows))  # loaded first, in their order
    lines = [
        f"Scenario `{a.scenario}`, seeds {seeds[0]}-{seeds[-1]} ({len(seeds)} runs each), "
        f"T = {load_scenario(a.scenario).horizon.horizon_slots} slots, mean ± 95 % CI. Made "
        f"{date.today()} with `python tools/heavy_table.py --scenario {a.scenario} --seeds "
        f"{a.seeds} --against {a.against}{''.join(' --load ' + f for f in a.load)}"
        f"{''.join(' --pool ' + x for x in a.pool)}"
        f"{' --labels ' + a.labels if a.labels else ''}{''.join(' ' + e for e in a.entries)}`"
        + (f" ({time.perf_counter() - t0:.0f} s wall, {a.workers} workers)." if jobs else "."),
        "",
        "| allocator | " + " | ".join(c for _, c, _ in COLUMNS) + " | act ms p50 | act ms p95 |",
        "|---|" + "---|" * (len(COLUMNS) + 2),
    ]
    for label in labels:
        r = [runs[label][s] for s in seeds]
        cells = [_fmt([x[k] for x in r], d) for k, _, d in COLUMNS]
        cells += [f"{np.median([x['latency_p50_ms'] for x in r]):.2f}"]
        cells += [f"{np.median([x['latency_p95_ms'] for x in r]):.2f}"]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    refs = [x for x in a.against.split(",") if x]
    for ref in refs:
        if ref not in runs:
            continue
        lines += [
            "",
            f"Paired differences against `{ref}` (allocator - {ref}, seed by seed, 95 % CI):",
            "",
            "| allocator | " + " | ".join(f"{n} diff" for _, n in PAIRED) + " |",
            "|---|" + "---|" * len(PAIRED),
        ]
        for label in labels:
            if label == ref:
                continue
            cells = []
            for key, _ in PAIRED:
                mean, half = paired(runs, label, ref, key)
                cells.append(f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}]")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    FsPath(a.out).parent.mkdir(parents=True, exist_ok=True)
    FsPath(a.out).write_text(text, encoding="utf-8")
    if a.json:
        FsPath(a.json).write_text(json.dumps(rows, indent=1, sort_keys=True), encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
