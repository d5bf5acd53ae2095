"""Which allocator the shipped scenarios should name as their default: measured (issue 24).

    python benchmarks/default_allocator.py                 # seeds 94001-94005, 1 worker
    python benchmarks/default_allocator.py --report-only   # rewrite the table from the cache

The candidates (``nearest``, ``greedy``, ``routing``; ``--allocators`` to change) on both
regimes and every horizon: gas_station and pathfinding at their default load, and
gas_station_heavy and pathfinding_heavy, at T = 100, 300 and 1440 slots (the heavy ones also
at 600), on held-out seeds. The runs are the jobs of ``python -m agents.experiments
generalisation`` and share its cache (``--out``, default ``runs/generalisation``), so the
heavy conditions cost nothing once that table is made. Writes
``docs/results/default_allocator.md``: completion per condition (mean over seeds), each
candidate's paired difference to nearest (95 % t interval), and the mean wait and distance,
the tie-breakers where completion is the same.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from agents.evaluate import parse_seeds  # noqa: E402
from agents.experiments.cache import Cache  # noqa: E402
from agents.experiments.generalisation import Condition, _gap, _metric, _records, plan, run  # noqa: E402
from agents.experiments.keys import SourceCheck, software_version  # noqa: E402
from desim.atomic import replacing  # noqa: E402

CONDITIONS = tuple(
    Condition(regime, f"{scenario} T={t}", scenario, horizon_slots=t)
    for regime, scenarios, horizons in (
        ("default", ("gas_station", "pathfinding"), (100, 300, 1440)),
        ("heavy", ("gas_station_heavy", "pathfinding_heavy"), (100, 300, 600, 1440)),
    )
    for scenario in scenarios
    for t in horizons
)


def render(jobs, cache, allocators, seeds, command) -> str:
    recs = _records(jobs, cache)
    lines = [
        "# The default allocator, chosen by measurement",
        "",
        f"Made by `{command}` ({software_version()}; {machine_line()}; the machine was shared).",
        f"Held-out seeds {seeds[0]}-{seeds[-1]} (none used for training or tuning); a cell with",
        "fewer seeds says so (n). Intervals: paired by seed, 95 % t.",
        "",
        "## Completion (%), mean over seeds, and the paired difference to nearest",
        "",
        "| condition | " + " | ".join(allocators) + " | "
        + " | ".join(f"{a} - nearest" for a in allocators if a != "nearest") + " |",
        "|---|" + "---|" * (2 * len(allocators) - 1),
    ]  # fmt: skip
    for cond in CONDITIONS:
        comp = {a: _metric(recs.get((cond.label, a), {}), "completion_pct") for a in allocators}
        cells = []
        for a in allocators:
            v = comp[a]
            n = len(v)
            cells.append(
                "—"
                if not v
                else f"{sum(v.values()) / n:.2f}" + ("" if n == len(seeds) else f" (n = {n})")
            )
        gaps = [_gap(comp[a], comp.get("nearest", {})) for a in allocators if a != "nearest"]
        lines.append(f"| {cond.group}: {cond.label} | " + " | ".join(cells + gaps) + " |")
    lines += [
        "",
        "## Mean wait (min) and distance (m), the tie-breakers",
        "",
        "| condition | " + " | ".join(f"{a} wait / distance" for a in allocators) + " |",
        "|---|" + "---|" * len(allocators),
    ]
    for cond in CONDITIONS:
        cells = []
        for a in allocators:
            r = recs.get((cond.label, a), {})
            w, d = _metric(r, "mean_wait_min"), _metric(r, "distance_m")
            cells.append(
                f"{sum(w.values()) / len(w):.2f} / {sum(d.values()) / len(d):.0f}" if w else "—"
            )
        lines.append(f"| {cond.group}: {cond.label} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="94001-94005")
    p.add_argument("--allocators", default="nearest,greedy,routing")
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--out", default="runs/generalisation")
    p.add_argument("--report", default="docs/results/default_allocator.md")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--conditions", default=None, help="run only these condition labels")
    args = p.parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    allocators = [a.strip() for a in args.allocators.split(",") if a.strip()]
    if "nearest" not in allocators:  # the reference of every difference (cheap, cached)
        allocators.insert(0, "nearest")
    if args.workers < 1:
        print(f"error: --workers: {args.workers}: need at least one", file=sys.stderr)
        return 2
    jobs = plan(CONDITIONS, allocators, {}, seeds, None)
    # the jobs' keys hold the package version, not the code: a record counts only while every
    # module its run loaded is unchanged (as in the generalisation command that shares them)
    cache = Cache(Path(args.out) / "cache", ("metrics",), valid=SourceCheck())
    if not args.report_only:
        wanted = None if args.conditions is None else set(args.conditions.split(","))
        if wanted is not None and not wanted <= {c.label for c in CONDITIONS}:
            print(f"error: --conditions: unknown in '{args.conditions}'", file=sys.stderr)
            return 2
        chosen = [j for j in jobs if wanted is None or j.condition.label in wanted]
        computed, cached = run(chosen, cache, args.workers)
        print(f"jobs: {len(jobs)} planned, {computed} computed, {cached} from the cache")
    command = (
        "python benchmarks/default_allocator.py"
        + (f" --seeds {args.seeds}" if args.seeds != "94001-94005" else "")
        + (
            f" --allocators {args.allocators}"
            if args.allocators != "nearest,greedy,routing"
            else ""
        )
    )
    report = Path(args.report)
    with replacing(report) as fh:
        fh.write(render(jobs, cache, allocators, seeds, command))
    print(f"written: {report}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
