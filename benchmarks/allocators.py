"""Allocator benchmark: every registered allocator on the same seeds, metrics with 95 % CIs.

Run from the repository root::

    python benchmarks/allocators.py [--quick] [--seeds N] [--workers 2] [--out FILE]

1. Quality: each allocator of :func:`desim.policy.available_policies` (learned ones too, once
   they are registered and can be built) runs ``gas_station`` and ``pathfinding`` for seeds
   1..N (default 10) at the default load (chi = 0.3, rho ~ 0.7) and at heavy load (chi = 0.5,
   rho ~ 1.1). Every metric of MODEL.md section 6 is reported as mean +- the half-width of
   its 95 % confidence interval (t distribution, N - 1 degrees of freedom).
2. Latency: milliseconds of ``policy.act`` per decision, median and 95th percentile, as CPU
   time of the process (``time.process_time``, robust to a busy machine) and as wall time, on
   ``gas_station`` (the default-load runs of 1.) and on ``gas_station_complex`` with 20 robots
   (``robots.count`` 20, routine rate scaled by 20/6 to keep rho ~ 0.64, 60 slots, 2 seeds).
3. Sanity: every allocator except ``random`` and ``patrol`` completes more than ``random``;
   ``greedy``, ``matching`` and ``auction`` differ somewhere (trace digests); the
   metaheuristics stay under 50 ms per decision on ``gas_station`` (p95 CPU time).

The Markdown report goes to ``--out`` (default ``benchmarks/allocators.md``; with ``--quick``
nothing is written unless ``--out`` is given) and to stdout. The last line printed is
``ratio: <dtppo-lookahead completion / routing completion>`` on ``gas_station_heavy`` (the
default-load ratio routing / greedy is printed above it). ``--quick``: 2 seeds, 20-slot
horizons, 10 slots of the 20-robot yard (a smoke run).

4. The heavy regime (docs/heavy_regime.md): the allocators of ``HEAVY_POLICIES`` on
   ``gas_station_heavy`` and ``pathfinding_heavy`` over the held-out seeds 100.. (``--heavy-seeds``,
   default 10; T = 300), with completion, time in system, wait, distance, energy, energy
   from chargers and the latency p50 / p95, and paired differences (seed by seed) against
   greedy and routing. ``--heavy-only`` runs just this part.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import multiprocessing as mp
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path as FsPath

import numpy as np

ROOT = FsPath(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from agents.evaluate import HEAVY_METRICS, run_seed  # noqa: E402
from agents.experiments.executors import one_torch_thread  # noqa: E402
from desim.decision import Decision  # noqa: E402
from desim.errors import PolicyError  # noqa: E402 - after the sys.path line
from desim.policy import Policy, available_policies, make_policy  # noqa: E402
from desim.scenario import Scenario, load_scenario, with_run_options  # noqa: E402
from desim.station import StationMap, build_station  # noqa: E402
from desim.stats import ci_text, mean_ci  # noqa: E402

QUALITY_SCENARIOS = ("gas_station", "pathfinding")
HEAVY_RATE = 0.5
LARGE = "gas_station_complex"
LARGE_ROBOTS = 20
METAHEURISTICS = ("pso", "ga", "aco")
LATENCY_LIMIT_MS = 50.0
#: (metric key, column label, decimals)
METRICS = (
    ("completion_pct", "completion %", 1),
    ("emergent_on_time_pct", "emergent on time %", 1),
    ("energy_wh", "energy Wh", 0),
    ("mean_wait_min", "mean wait min", 2),
    ("completion_min", "completion time min", 2),
    ("cost", "cost", 0),
    ("distance_m", "distance m", 0),
    ("mean_backlog", "mean B", 2),
    ("mean_deficit_wh", "mean D", 2),
)
HEAVY_SCENARIOS = ("gas_station_heavy", "pathfinding_heavy")
HEAVY_POLICIES = (
    "random",
    "greedy",
    "nearest",
    "routing",
    "pso",
    "ga",
    "aco",
    "ly",
    "dqn",
    "ddqn",
    "drl",
    "dtppo-noly",
    "dtppo",
    "lookahead",
    "dtppo-lookahead",
)
HEAVY_FIRST_SEED = 100


@dataclass(frozen=True)
class Job:
    scenario: str
    policy: str
    seed: int
    rate: float | None  # routine rate override (1/min), None = the scenario's
    robots: int | None
    horizon_slots: int | None


@dataclass
class Result:
    job: Job
    metrics: dict[str, float] = field(default_factory=dict)
    digest: str = ""
    cpu_ms: list[float] = field(default_factory=list)
    wall_ms: list[float] = field(default_factory=list)
    error: str = ""


_STATIONS: dict[str, StationMap] = {}  # per worker process: one station per scenario name


def scenario_of(job: Job) -> Scenario:
    return with_run_options(
        load_scenario(job.scenario),
        horizon_slots=job.horizon_slots,
        robots=job.robots,
        rate=job.rate,
    )


class _Timed:
    """A policy whose every ``act`` is timed into ``out`` (CPU and wall milliseconds)."""

    def __init__(self, policy: Policy, out: Result):
        self.policy, self.out = policy, out

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def act(self, decision: Decision) -> int:
        w0, c0 = time.perf_counter(), time.process_time()
        action = self.policy.act(decision)
        self.out.cpu_ms.append((time.process_time() - c0) * 1e3)
        self.out.wall_ms.append((time.perf_counter() - w0) * 1e3)
        return action


def run_job(job: Job) -> Result:
    """One run; decision latency measured around every ``policy.act``."""
    sc = scenario_of(job)
    station = _STATIONS.get(job.scenario)
    if station is None:
        station = _STATIONS[job.scenario] = build_station(sc)
    out = Result(job)
    try:
        policy = make_policy(job.policy, sc)
    except PolicyError as err:
        out.error = str(err)
        return out
    one_torch_thread()  # as the experiment runner: two workers must not oversubscribe 2 cores
    sim = run_seed(sc, _Timed(policy, out), job.seed, station=station)
    row = sim.metrics().as_row()
    out.metrics = {key: float(row[key]) for key, _, _ in METRICS + HEAVY_METRICS}
    out.digest = sim.recorder.digest()
    return out


# ---------------------------------------------------------------------- statistics
def fmt_ci(values: list[float], decimals: int) -> str:
    return ci_text(*mean_ci(values), digits=decimals)


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


# ---------------------------------------------------------------------- report
def quality_table(
    results: list[Result], scenario: str, rate: float | None, names: list[str]
) -> list[str]:
    head = "| allocator | " + " | ".join(label for _, label, _ in METRICS) + " |"
    lines = [head, "|" + "---|" * (len(METRICS) + 1)]
    for name in names:
        runs = [
            r
            for r in results
            if r.job.scenario == scenario
            and r.job.rate == rate
            and r.job.policy == name
            and r.job.robots is None
            and not r.error
        ]
        if not runs:
            continue
        cells = [fmt_ci([r.metrics[key] for r in runs], dec) for key, _, dec in METRICS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines


def latency_rows(results: list[Result], names: list[str]) -> tuple[list[str], dict[str, float]]:
    lines = [
        "| allocator | gas_station CPU median | CPU p95 | wall p95 | "
        f"{LARGE} x{LARGE_ROBOTS} CPU median | CPU p95 | wall p95 | decisions (gas_station) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    p95_gas: dict[str, float] = {}
    for name in names:
        gas = [
            r
            for r in results
            if r.job.policy == name
            and r.job.scenario == "gas_station"
            and r.job.rate is None
            and not r.error
        ]
        big = [
            r for r in results if r.job.policy == name and r.job.scenario == LARGE and not r.error
        ]
        if not gas:
            continue
        g_cpu = [x for r in gas for x in r.cpu_ms]
        g_wall = [x for r in gas for x in r.wall_ms]
        b_cpu = [x for r in big for x in r.cpu_ms]
        b_wall = [x for r in big for x in r.wall_ms]
        p95_gas[name] = percentile(g_cpu, 95)
        lines.append(
            f"| {name} | {statistics.median(g_cpu):.2f} | {p95_gas[name]:.2f} | "
            f"{percentile(g_wall, 95):.2f} | "
            + (
                f"{statistics.median(b_cpu):.2f} | {percentile(b_cpu, 95):.2f} | "
                f"{percentile(b_wall, 95):.2f}"
                if b_cpu
                else "- | - | -"
            )
            + f" | {len(g_cpu)} |"
        )
    return lines, p95_gas


def completion(results: list[Result], name: str, scenario: str, rate: float | None) -> float:
    vals = [
        r.metrics["completion_pct"]
        for r in results
        if r.job.policy == name
        and r.job.scenario == scenario
        and r.job.rate == rate
        and r.job.robots is None
        and not r.error
    ]
    return float(np.mean(vals)) if vals else math.nan


def sanity(results: list[Result], names: list[str], p95_gas: dict[str, float]) -> list[str]:
    lines = []
    for scenario in QUALITY_SCENARIOS:
        for rate in (None, HEAVY_RATE):
            base = completion(results, "random", scenario, rate)
            load = "default load" if rate is None else f"chi = {rate}"
            if math.isnan(base):
                lines.append(f"- {scenario}, {load}: random not run, no comparison")
                continue
            below = [
                f"{n} {completion(results, n, scenario, rate):.1f}"
                for n in names
                if n not in ("random", "patrol")
                and not math.isnan(completion(results, n, scenario, rate))
                and not completion(results, n, scenario, rate) > base
            ]
            verdict = "PASS" if not below else "FAIL: " + ", ".join(below)
            lines.append(
                f"- {scenario}, {load}: everyone but random/patrol completes more than random "
                f"({base:.1f} %): {verdict}"
            )
    digests: dict[str, dict[tuple, str]] = {n: {} for n in ("greedy", "matching", "auction")}
    for r in results:
        if r.job.policy in digests and not r.error and r.job.robots is None:
            digests[r.job.policy][(r.job.scenario, r.job.rate, r.job.seed)] = r.digest
    pairs = []
    for a, b in (("greedy", "matching"), ("greedy", "auction"), ("matching", "auction")):
        keys = sorted(set(digests[a]) & set(digests[b]), key=str)
        differ = sum(digests[a][k] != digests[b][k] for k in keys)
        pairs.append(f"{a}/{b} differ in {differ} of {len(keys)} runs")
    lines.append("- greedy, matching, auction traces: " + "; ".join(pairs))
    if not any(n in p95_gas for n in METAHEURISTICS):
        return lines
    slow = [
        f"{n} {p95_gas[n]:.1f} ms" for n in METAHEURISTICS if p95_gas.get(n, 0) >= LATENCY_LIMIT_MS
    ]
    lines.append(
        f"- metaheuristics under {LATENCY_LIMIT_MS:.0f} ms per decision on gas_station (p95 CPU): "
        + (
            "PASS ("
            + ", ".join(f"{n} {p95_gas.get(n, math.nan):.1f} ms" for n in METAHEURISTICS)
            + ")"
            if not slow
            else "FAIL: " + ", ".join(slow)
        )
    )
    return lines


def report(
    results: list[Result], names: list[str], args: argparse.Namespace, command: str, wall_s: float
) -> tuple[list[str], float]:
    seeds = args.seeds
    lines = [
        "# Allocator benchmark",
        "",
        f"Made by `{command}` on {dt.date.today().isoformat()} in {wall_s / 60:.1f} min "
        f"({args.workers} worker processes).",
        "",
        machine_line(),
        "",
        f"Seeds 1..{seeds} per scenario; every cell is the mean ± the half-width of its 95 % "
        "confidence interval (t distribution). Metrics of MODEL.md section 6: completion %, "
        "emergent alarms finished before their deadline %, system energy (Wh), mean waiting time "
        "of started tasks (min), mean completion time F of completed tasks (min), cost C, moving "
        "distance (m), time-average B (tasks in the system) and D (energy deficit, Wh).",
    ]
    if args.horizon_slots:
        lines.append(f"Horizon: {args.horizon_slots} slots (a short run).")
    skipped = sorted({r.job.policy + ": " + r.error for r in results if r.error})
    if skipped:
        lines += ["", "Not run (could not be built): " + "; ".join(skipped)]
    for rate, title in (
        (None, "default load (chi = 0.3, rho ~ 0.7)"),
        (HEAVY_RATE, f"heavy load (chi = {HEAVY_RATE}, rho ~ 1.1)"),
    ):
        for scenario in QUALITY_SCENARIOS:
            lines += ["", f"## {scenario}, {title}", ""]
            lines += quality_table(results, scenario, rate, names)
    lat, p95_gas = latency_rows(results, names)
    lines += [
        "",
        "## Decision latency (ms per decision)",
        "",
        f"CPU time of `policy.act` per decision (median, p95) and wall-time p95; gas_station: the "
        f"default-load runs above; {LARGE} x{LARGE_ROBOTS}: `robots.count` {LARGE_ROBOTS}, routine "
        f"rate x{LARGE_ROBOTS}/6, {args.large_slots} slots (a shorter horizon), seeds 1-2.",
        "",
        *lat,
        "",
        "## Sanity",
        "",
        *sanity(results, names, p95_gas),
    ]
    ratio = completion(results, "routing", "gas_station", None) / completion(
        results, "greedy", "gas_station", None
    )
    return lines, ratio


def heavy_jobs(args: argparse.Namespace) -> list[Job]:
    names = [n for n in HEAVY_POLICIES if n in available_policies()]
    if args.policies:
        names = [n for n in names if n in args.policies.split(",")]
    seeds = range(HEAVY_FIRST_SEED, HEAVY_FIRST_SEED + args.heavy_seeds)
    jobs = [
        Job(scenario, name, s, None, None, args.horizon_slots)
        for scenario in HEAVY_SCENARIOS
        for name in names
        for s in seeds
    ]  # the look-ahead ones first: they are the stragglers
    return sorted(jobs, key=lambda j: "lookahead" not in j.policy)


def _paired(runs: dict[tuple[str, int], Result], a: str, b: str, key: str, seeds) -> str:
    diffs = [
        runs[(a, s)].metrics[key] - runs[(b, s)].metrics[key]
        for s in seeds
        if (a, s) in runs and (b, s) in runs
    ]
    mean, half = mean_ci(diffs)
    if math.isnan(half):
        return f"{mean:+.2f} (n = {len(diffs)})"
    return f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}]"


def heavy_report(results: list[Result], args: argparse.Namespace) -> tuple[list[str], float]:
    """The heavy-regime tables and the final ratio (dtppo-lookahead / routing completion)."""
    seeds = list(range(HEAVY_FIRST_SEED, HEAVY_FIRST_SEED + args.heavy_seeds))
    lines = [
        "",
        "## The heavy regime",
        "",
        f"Seeds {seeds[0]}-{seeds[-1]}, T = {args.horizon_slots or 300} slots; mean ± 95 % CI; "
        "latency: CPU ms of `policy.act` per decision, median over the runs of each run's "
        "p50 and p95. Paired differences are allocator minus reference, seed by seed.",
    ]
    skipped = sorted(
        {
            r.job.policy + ": " + r.error
            for r in results
            if r.error and r.job.scenario in HEAVY_SCENARIOS
        }
    )
    if skipped:
        lines += ["", "Not run (could not be built): " + "; ".join(skipped)]
    ratio = math.nan
    for scenario in HEAVY_SCENARIOS:
        runs = {
            (r.job.policy, r.job.seed): r
            for r in results
            if r.job.scenario == scenario and not r.error
        }
        names = [n for n in HEAVY_POLICIES if any((n, s) in runs for s in seeds)]
        head = " | ".join(label for _, label, _ in HEAVY_METRICS)
        lines += [
            "",
            f"### {scenario}",
            "",
            f"| allocator | {head} | act ms p50 | act ms p95 | vs greedy | vs routing |",
            "|" + "---|" * (len(HEAVY_METRICS) + 5),
        ]
        for name in names:
            mine = [runs[(name, s)] for s in seeds if (name, s) in runs]
            cells = [fmt_ci([r.metrics[k] for r in mine], d) for k, _, d in HEAVY_METRICS]
            cells.append(f"{np.median([percentile(r.cpu_ms, 50) for r in mine]):.2f}")
            cells.append(f"{np.median([percentile(r.cpu_ms, 95) for r in mine]):.2f}")
            for ref in ("greedy", "routing"):
                cells.append(
                    "" if name == ref else _paired(runs, name, ref, "completion_pct", seeds)
                )
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if scenario == "gas_station_heavy" and "dtppo-lookahead" in names and "routing" in names:
            ratio = completion_of(runs, "dtppo-lookahead", seeds) / completion_of(
                runs, "routing", seeds
            )
    return lines, ratio


def completion_of(runs: dict[tuple[str, int], Result], name: str, seeds) -> float:
    return float(np.mean([runs[(name, s)].metrics["completion_pct"] for s in seeds]))


def jobs_for(names: list[str], args: argparse.Namespace) -> list[Job]:
    jobs = []
    seeds = range(1, args.seeds + 1)
    for rate in (None, HEAVY_RATE):
        for scenario in QUALITY_SCENARIOS:
            for name in names:
                jobs += [Job(scenario, name, s, rate, None, args.horizon_slots) for s in seeds]
    large_rate = load_scenario(LARGE).tasks.routine_rate_per_min * LARGE_ROBOTS / 6
    for name in names:
        jobs += [Job(LARGE, name, s, large_rate, LARGE_ROBOTS, args.large_slots) for s in (1, 2)]
    # the slowest first, so the pool does not end on one long straggler
    return sorted(jobs, key=lambda j: (j.scenario != LARGE, j.policy not in ("ly", "routing")))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a short smoke run")
    p.add_argument("--seeds", type=int, default=None, help="seeds per scenario (default 10)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--out", default=None, help="Markdown report (default benchmarks/allocators.md)")
    p.add_argument("--policies", default=None, help="comma-separated subset (default: all)")
    p.add_argument("--heavy-seeds", type=int, default=None, help="heavy-regime seeds (10)")
    p.add_argument("--heavy-only", action="store_true", help="only the heavy-regime part")
    args = p.parse_args(argv)
    args.heavy_seeds = args.heavy_seeds or (2 if args.quick else 10)
    args.seeds = args.seeds or (2 if args.quick else 10)
    args.horizon_slots = 20 if args.quick else None
    args.large_slots = 10 if args.quick else 60
    out = args.out or (None if args.quick else str(ROOT / "benchmarks" / "allocators.md"))
    names = list(available_policies())
    if args.policies:
        names = [n for n in names if n in args.policies.split(",")]
    command = "python benchmarks/allocators.py" + "".join(
        f" {a}" for a in (argv if argv is not None else sys.argv[1:])
    )
    jobs = ([] if args.heavy_only else jobs_for(names, args)) + heavy_jobs(args)
    print(f"{len(jobs)} runs on {args.workers} workers", flush=True)
    start = time.perf_counter()
    results: list[Result] = []
    ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
    with ctx.Pool(args.workers) as pool:
        for i, res in enumerate(pool.imap_unordered(run_job, jobs), 1):
            results.append(res)
            if i % 10 == 0 or i == len(jobs):
                print(f"  {i}/{len(jobs)} runs, {time.perf_counter() - start:.0f} s", flush=True)
    wall = time.perf_counter() - start
    heavy = [r for r in results if r.job.scenario in HEAVY_SCENARIOS]
    lines: list[str] = []
    if not args.heavy_only:
        lines, default_ratio = report(
            [r for r in results if r.job.scenario not in HEAVY_SCENARIOS],
            names,
            args,
            command,
            wall,
        )
    else:
        default_ratio = math.nan
        lines = [
            "# Allocator benchmark: the heavy regime",
            "",
            f"Made by `{command}`.",
            "",
            machine_line(),
        ]
    heavy_lines, ratio = heavy_report(heavy, args)
    lines += heavy_lines
    text = "\n".join(lines) + "\n"
    if out:
        FsPath(out).write_text(text, encoding="utf-8")
    print(text)
    if not args.heavy_only:
        print(f"default-load routing / greedy completion: {default_ratio:.4f}")
    print(f"ratio: {ratio:.4f}")


if __name__ == "__main__":
    main()
