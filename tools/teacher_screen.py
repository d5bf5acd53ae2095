#!/usr/bin/env python3
"""Screen cheap teacher rules against ``nearest`` and the cluster teacher on tuning seeds.

    python tools/teacher_screen.py --spec nearest --spec cluster --spec spatial:beta=0.1 \\
        --out runs/teacher-screen/screen.jsonl
    python tools/teacher_screen.py --report runs/teacher-screen/screen.jsonl

``--spec NAME[:KEY=VALUE,...]`` (repeatable): a registered allocator with its
``--policy-set`` changes, ``cluster`` (the shipped generalist's teacher,
:class:`agents.generalist.ClusterTeacher`) or ``learned:CHECKPOINT`` (a generalist network). ``--cond SCENARIO:T:M`` (repeatable; default: the
eight conditions below) names a condition as ``tools/generalist_eval.py`` builds it (a fleet
M other than the scenario's scales the routine rate with M). Seeds: ``--seeds`` for the
conditions with T <= 300, ``--long-seeds`` for the longer ones; the held-out seeds
(93001-93010, 94001-94100) are refused. Runs go in blocks of ``--block`` seeds, every
condition and spec on a block before the next (so a report at any moment is balanced); each
finished run is one JSON line in ``--out`` and is not run again (resumable); progress lines
go to ``--log``. ``--report`` prints, per condition and spec, the mean completion and the
paired differences from ``nearest`` and from ``cluster`` (``--refs A,B``: two other specs)
with 95 % t intervals over the common seeds, then a summary line per spec. One process, one thread.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tools.teacher_probe import done_keys, parse_spec  # noqa: E402 - after the path

#: (scenario, T slots, M): M = 4 at T = 100, 300, 1440 on both heavy stations, and
#: gas_station_heavy with M = 8 and 12 (rates 3.6 and 5.4 / min) at T = 300
DEFAULT_CONDITIONS = (
    ("gas_station_heavy", 100, 4),
    ("pathfinding_heavy", 100, 4),
    ("gas_station_heavy", 300, 4),
    ("pathfinding_heavy", 300, 4),
    ("gas_station_heavy", 300, 8),
    ("gas_station_heavy", 300, 12),
    ("gas_station_heavy", 1440, 4),
    ("pathfinding_heavy", 1440, 4),
)
REFS = ("nearest", "cluster")
HELD_OUT = set(range(93001, 93011)) | set(range(94001, 94101))


def _cond(text: str) -> tuple[str, int, int]:
    try:
        name, t, m = text.split(":")
        return name, int(t), int(m)
    except ValueError:
        raise SystemExit(f"error: --cond {text}: not SCENARIO:T:M") from None


def build(text: str, scenario):
    """The policy of spec ``text`` for ``scenario``."""
    import agents.registry  # noqa: F401 - registers every allocator
    from agents.generalist import ClusterTeacher
    from desim.policy import make_policy

    if text.startswith("learned:"):  # a generalist checkpoint: learned:PATH
        import torch

        from agents.learned_policy import LearnedPolicy

        torch.set_num_threads(1)
        return LearnedPolicy(text.split(":", 1)[1], scenario)
    name, params = parse_spec(text, "--spec")
    if name == "cluster":
        if params:
            raise SystemExit("error: --spec cluster takes no parameters (use spatial:...)")
        return ClusterTeacher(scenario)
    return make_policy(name, scenario, **params)


def screen(a: argparse.Namespace) -> int:
    import torch

    from agents.evaluate import parse_seeds, run_seed
    from desim.station import build_station
    from tools.generalist_eval import condition

    torch.set_num_threads(1)
    short, long_ = parse_seeds(a.seeds), parse_seeds(a.long_seeds)
    bad = sorted(HELD_OUT & (set(short) | set(long_)))
    if bad:
        print(f"error: --seeds: {bad[0]} is a held-out seed (never screened on)", file=sys.stderr)
        return 2
    conds = [_cond(c) for c in a.cond] if a.cond else list(DEFAULT_CONDITIONS)
    specs = a.spec or ["nearest", "cluster"]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = done_keys(out, "condition", "spec", "seed")

    def say(text: str) -> None:
        if not a.log:
            print(text, file=sys.stderr, flush=True)
            return
        with open(a.log, "a") as f:
            f.write(text + "\n")

    built: dict = {}
    start = time.monotonic()
    blocks = max(len(short), len(long_))
    for b0 in range(0, blocks, a.block):
        for name, horizon, robots in conds:
            seeds = (short if horizon <= 300 else long_)[b0 : b0 + a.block]
            if not seeds:
                continue
            label = f"{name} T={horizon} M={robots}"
            if label not in built:
                sc = condition(name, horizon, robots)
                built[label] = (sc, build_station(sc))
            sc, station = built[label]
            for seed in seeds:
                for text in specs:
                    if (label, text, seed) in done:
                        continue
                    if a.stop_after_min and time.monotonic() - start > 60 * a.stop_after_min:
                        say("stopped (--stop-after-min)")
                        return 0
                    policy = build(text, sc)
                    c0 = time.process_time()
                    m = run_seed(sc, policy, seed, station=station).metrics()
                    rec = {
                        "condition": label,
                        "spec": text,
                        "seed": seed,
                        "completion_pct": m.completion_pct,
                        "charges": m.charges,
                        "cpu_s": round(time.process_time() - c0, 3),
                    }
                    with out.open("a") as f:
                        f.write(json.dumps(rec) + "\n")
                    done.add((label, text, seed))
                    say(
                        f"{time.strftime('%H:%M:%S')} {label} {text} seed {seed}: "
                        f"{m.completion_pct:.2f} % ({rec['cpu_s']:.1f} CPU s)"
                    )
    return 0


def _paired(runs: dict, spec: str, ref: str) -> tuple[int, float, float]:
    from desim.stats import mean_ci

    seeds = sorted(set(runs.get(spec, {})) & set(runs.get(ref, {})))
    diffs = [runs[spec][s] - runs[ref][s] for s in seeds]
    mean, half = mean_ci(diffs)
    return len(seeds), mean, half


def report(
    paths: list[str], specs_only: list[str] | None = None, refs: tuple[str, str] = REFS
) -> int:
    """The Markdown tables of the runs in ``paths``, differences from the two ``refs``."""
    runs: dict[str, dict[str, dict[int, float]]] = defaultdict(lambda: defaultdict(dict))
    charges: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    cpu: dict[str, list[float]] = defaultdict(list)
    order: list[str] = []
    for path in paths:
        for line in Path(path).read_text().splitlines():
            r = json.loads(line)
            runs[r["condition"]][r["spec"]][r["seed"]] = r["completion_pct"]
            charges[r["condition"]][r["spec"]].append(r["charges"])
            cpu[r["spec"]].append(r["cpu_s"])
            if r["spec"] not in order:
                order.append(r["spec"])
    specs = [s for s in order if not specs_only or s in specs_only]
    print(
        f"| condition | spec | n | mean | charges/run | - {refs[0]} [95 % CI] "
        f"| - {refs[1]} [95 % CI] |"
    )
    print("|---|---|---|---|---|---|---|")
    summary: dict[str, list] = defaultdict(list)
    for cond in runs:
        for spec in specs:
            if spec not in runs[cond]:
                continue
            vals = list(runs[cond][spec].values())
            cells = [cond, f"`{spec}`", str(len(vals)), f"{np.mean(vals):.2f}"]
            cells.append(f"{np.mean(charges[cond][spec]):.1f}")
            for ref in refs:
                if spec == ref or ref not in runs[cond]:
                    cells.append("")
                    continue
                n, mean, half = _paired(runs[cond], spec, ref)
                cells.append(f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}] (n={n})")
                summary[spec].append((cond, ref, mean, half))
            print("| " + " | ".join(cells) + " |")
    print()
    print(
        f"| spec | mean gain over {refs[0]} (avg of conditions) | conditions above {refs[1]} "
        f"| significantly above {refs[0]} | significantly below {refs[0]} "
        f"| significantly vs {refs[1]} (+/-) | CPU s/run (median) |"
    )
    print("|---|---|---|---|---|---|---|")
    for spec in specs:
        vs_n = [(c, m, h) for c, ref, m, h in summary[spec] if ref == refs[0]]
        vs_c = [(c, m, h) for c, ref, m, h in summary[spec] if ref == refs[1]]
        above = sum(1 for _, m, _ in vs_c if m > 0)
        sig_up = sum(1 for _, m, h in vs_n if m - h > 0)
        sig_dn = sum(1 for _, m, h in vs_n if m + h < 0)
        c_up = sum(1 for _, m, h in vs_c if m - h > 0)
        c_dn = sum(1 for _, m, h in vs_c if m + h < 0)
        gain = np.mean([m for _, m, _ in vs_n]) if vs_n else float("nan")
        print(
            f"| `{spec}` | {gain:+.3f} | {above}/{len(vs_c)} | {sig_up}/{len(vs_n)} | "
            f"{sig_dn}/{len(vs_n)} | +{c_up} / -{c_dn} | {np.median(cpu[spec]):.2f} |"
        )
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--spec", action="append", default=[], help="NAME[:KEY=VALUE,...]")
    p.add_argument("--cond", action="append", default=[], help="SCENARIO:T:M")
    p.add_argument("--seeds", default="500-559", help="seeds of the conditions with T <= 300")
    p.add_argument("--long-seeds", default="500-519", help="seeds of the longer conditions")
    p.add_argument("--block", type=int, default=10, help="seeds per block", metavar="N")
    p.add_argument("--out", default="runs/teacher-screen/screen.jsonl")
    p.add_argument("--log", default="", help="progress lines here (default: stderr)")
    p.add_argument("--stop-after-min", type=float, default=0.0)
    p.add_argument("--report", nargs="+", default=None, metavar="FILE")
    p.add_argument("--only", action="append", default=None, help="report only these specs")
    p.add_argument(
        "--refs", default=",".join(REFS), help="the two specs the report compares with (A,B)"
    )
    a = p.parse_args(argv)
    if a.report:
        refs = tuple(a.refs.split(","))
        if len(refs) != 2:
            print(f"error: --refs: '{a.refs}' is not two specs A,B", file=sys.stderr)
            return 2
        return report(a.report, a.only, (refs[0], refs[1]))
    return screen(a)


if __name__ == "__main__":
    raise SystemExit(main())
