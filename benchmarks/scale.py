"""Scale benchmark: station build, CPU per simulated robot-hour and decision latency by size.

Run from the repository root::

    python benchmarks/scale.py [--quick] [--hours H] [--routing-hours H] [--dtppo-hours H]

Three sizes, (robots, points, map): (4, 46, gas_station), (20, 126, gas_station_complex) and
(100, 1000, yard512, the 512 x 512 yard of ``tools/make_scale.py``), each at the same task
rate per robot (chi = 0.075 per robot per minute, gas_station's 0.3 for its 4 robots), so a
robot has about as much to do everywhere. For each size, one line a figure:

1. Station build: CPU seconds and peak traced memory (tracemalloc) of ``build_station``.
2. Greedy and routing over a fixed simulated span (``--hours``, ``--routing-hours``), seed 1,
   the trace digested but not kept (a long run's way), on a station built beforehand: CPU
   seconds of the run (``time.process_time``, the allocator included), CPU per simulated
   robot-hour, the distance fields computed (and loaded) and the bytes the cache holds at
   the end. Greedy runs ``--repeats`` times (the same trace each time) on the maps without a
   store and the ratios printed after the sizes use the median CPU per robot-hour; on
   yard512's warm store it runs once here and once a round in 4., whose median they use.
3. Decision latency of greedy, routing and dtppo: p50 and p95 of the CPU time of
   ``policy.act`` over the decisions of those runs (dtppo over ``--dtppo-hours``).

On a map where the field store applies (:mod:`planning.fieldstore`, 65,536 cells or more:
yard512) greedy runs three times, in a fresh temporary store: *store off* (every field
computed in the run, nothing written), *cold store* (computed and written: a map's first run)
and *warm store* (every field loaded: the runs after it); routing and dtppo run on the warm
store. Smaller maps have no store: their fields are computed in the run.

4. The ratio in rounds (``--rounds``, default 5): each round times one greedy run of yard512
   on the warm store and, right before or after it (the order alternates), greedy runs of
   gas_station until they took 1 s of CPU (a 24 h gas_station run is 0.1 s: one blip moves
   a single one), both over the ``--hours`` span; the round's ratio is yard512's CPU per
   robot-hour over the median of gas_station's. The two sizes are thus timed in the same
   seconds: this machine's speed moves by up to 2x between minutes, which a ratio of two
   sizes timed minutes apart (the medians of 2.) takes in full.

The last line is ``ratio: <median of the rounds' ratios>``, greedy CPU per robot-hour at 100
robots on the warm store over that on gas_station (target: at most 2): a map's fields are
computed once and loaded by every later run, so the warm figure is the cost per robot-hour
of a run; the lines before it give the ratios of the medians of 2., with the store off and
cold too. The process's peak RSS is printed before them.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

ROOT = FsPath(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from desim.policy import make_policy  # noqa: E402 - after the sys.path line
from desim.scenario import Scenario, load_scenario, with_overrides  # noqa: E402
from desim.sim import Simulation  # noqa: E402
from desim.station import build_station  # noqa: E402
from desim.trace import Recorder  # noqa: E402
from planning.fieldstore import STORE_MIN_CELLS  # noqa: E402

MIB = 1024 * 1024
CHI_PER_ROBOT = 0.075  # routine tasks per robot per minute (gas_station: 0.3 for 4 robots)
SIZES = (("gas_station", 4), ("gas_station_complex", 20), ("yard512", 100))


@dataclass
class Run:
    cpu_s: float
    robot_hours: float
    latencies: list[float]
    fields: int
    loaded: int
    cache_bytes: int
    digest: str

    @property
    def per_robot_hour(self) -> float:
        return self.cpu_s / self.robot_hours


def scenario(name: str, robots: int, hours: float) -> Scenario:
    base = load_scenario(name)
    slots = max(1, round(hours * 3600.0 / base.horizon.slot_s))
    return with_overrides(
        base,
        **{
            "robots.count": robots,
            "tasks.routine_rate_per_min": CHI_PER_ROBOT * robots,
            "horizon.horizon_slots": slots,
        },
    )


def build(sc: Scenario) -> tuple[float, int]:
    """CPU seconds and peak traced bytes of one station build."""
    tracemalloc.start()
    c0 = time.process_time()
    build_station(sc)
    cpu = time.process_time() - c0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return cpu, peak


def run(sc: Scenario, policy_name: str, store: str | None, seed: int = 1) -> Run:
    """One run to the horizon on a fresh station (built outside the timing) whose field
    cache uses the store directory ``store`` (None: no store)."""
    station = build_station(sc, field_store=store)
    policy = make_policy(policy_name, sc)
    policy.reset(seed)
    rec = Recorder(keep=False, path=None, digest=True)
    latencies: list[float] = []
    clock = time.process_time
    c0 = clock()
    sim = Simulation(sc, seed=seed, recorder=rec, station=station)
    while (decision := sim.run_until_decision()) is not None:
        t0 = clock()
        action = policy.act(decision)
        latencies.append(clock() - t0)
        sim.answer(decision, action)
    rec.close()
    cpu = clock() - c0
    hours = sim.now / 3600.0
    cache = station.distances
    return Run(
        cpu,
        hours * sc.robots.count,
        latencies,
        cache.computed,
        cache.loaded,
        cache.nbytes,
        rec.digest()[:12],
    )


def quantiles_ms(values: list[float]) -> tuple[float, float]:
    if len(values) < 2:
        v = values[0] * 1e3 if values else float("nan")
        return v, v
    q = statistics.quantiles(values, n=20, method="inclusive")
    return statistics.median(values) * 1e3, q[18] * 1e3


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="short spans (the smoke test)")
    p.add_argument("--hours", type=float, default=24.0, help="simulated span of greedy (h)")
    p.add_argument(
        "--routing-hours",
        type=float,
        default=None,
        help="simulated span of routing on yard512 (h; default 0.1; the others: 1 h)",
    )
    p.add_argument("--dtppo-hours", type=float, default=1.0, help="span of dtppo (h)")
    p.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="greedy runs of each size without a field store whose median CPU per robot-hour "
        "the ratios use (a 24 h gas_station run is 0.12 s of CPU: one blip moves it); yard512's "
        "warm runs are those of the rounds",
    )
    p.add_argument(
        "--rounds",
        type=int,
        default=5,
        help="rounds of the final ratio: yard512 (warm store) and gas_station timed side by side",
    )
    args = p.parse_args(argv)
    if args.rounds < 1:
        p.error(f"--rounds: at least 1, got {args.rounds}")
    if args.quick:
        args.hours, args.dtppo_hours, args.repeats, args.rounds = 0.25, 0.25, 2, 2
        args.routing_hours = args.routing_hours or 0.02
    print(machine_line(f"numpy {np.__version__}"))
    t0 = time.perf_counter()
    make_policy("greedy", load_scenario("gas_station"))  # imports the plugins (agents, torch)
    print(f"policy registry first use: {time.perf_counter() - t0:.3f} s")
    t0 = time.perf_counter()
    warm = build_station(load_scenario("tiny"))  # loads the compiled kernels (numba's cache)
    warm.distances.path(warm.points[0].cell, warm.docks[0])
    warm.distances.field(warm.docks[0])
    print(f"distance kernels first use: {time.perf_counter() - t0:.3f} s")
    t0 = time.perf_counter()
    run(load_scenario("tiny"), "greedy", None)  # the plant's first-run costs, not timed below
    print(f"warm-up run (tiny, greedy): {time.perf_counter() - t0:.3f} s")

    with tempfile.TemporaryDirectory(prefix="gastwin-scale-fields-") as store:
        per_hour = sizes(args, store)
        ratios, warm = rounds(args, store)
    per_hour["yard512"] = statistics.median(warm)
    print(
        f"yard512 (100 robots) greedy {args.hours:g} h (warm store): median "
        f"{per_hour['yard512'] * 1e3:.2f} ms CPU per robot-hour of the {len(warm)} rounds' runs"
    )
    base = per_hour["gas_station"]
    for name, _ in SIZES[1:]:
        print(
            f"greedy CPU per robot-hour {name} / gas_station (medians): {per_hour[name] / base:.3f}"
        )
    for label in ("store off", "cold store"):
        print(
            f"greedy CPU per robot-hour yard512 ({label}) / gas_station: "
            f"{per_hour[f'yard512 {label}'] / base:.3f}"
        )
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    print(f"peak RSS of this process: {rss:.0f} MiB")
    print(
        f"the ratio below: the median of {len(ratios)} rounds "
        f"({', '.join(f'{x:.3f}' for x in ratios)}), yard512 on the warm store"
    )
    print(f"ratio: {statistics.median(ratios):.3f}")


def rounds(args: argparse.Namespace, store_dir: str) -> tuple[list[float], list[float]]:
    """Section 4: per round, yard512's greedy CPU per robot-hour on the warm store (filled by
    :func:`sizes`) over the median of gas_station's, timed in the same seconds. Returns the
    rounds' ratios and yard512's CPU per robot-hour in each."""
    big = scenario("yard512", 100, args.hours)
    small = scenario("gas_station", 4, args.hours)
    min_cpu = 0.2 if args.quick else 1.0
    ratios: list[float] = []
    warm: list[float] = []

    def time_small() -> list[float]:
        runs: list[Run] = []
        while sum(r.cpu_s for r in runs) < min_cpu or len(runs) < 3:
            runs.append(run(small, "greedy", None))
        return [r.per_robot_hour for r in runs]

    for i in range(args.rounds):
        if i % 2 == 0:
            figures = time_small()
            y = run(big, "greedy", store_dir)
        else:
            y = run(big, "greedy", store_dir)
            figures = time_small()
        g = statistics.median(figures)
        ratios.append(y.per_robot_hour / g)
        warm.append(y.per_robot_hour)
        print(
            f"round {i + 1} of {args.rounds}: yard512 (warm store) {y.per_robot_hour * 1e3:.2f} ms "
            f"CPU per robot-hour ({y.loaded} fields loaded, digest {y.digest}), gas_station "
            f"median {g * 1e3:.2f} ms of {len(figures)} runs, ratio {ratios[-1]:.3f}"
        )
    return ratios, warm


def print_run(label: str, policy_name: str, hours: float, r: Run, store: str) -> None:
    if policy_name != "dtppo":
        loaded = f", {r.loaded} loaded" if r.loaded else ""
        print(
            f"{label} {policy_name} {hours:g} h ({store}): {r.cpu_s:.3f} s CPU, "
            f"{r.per_robot_hour * 1e3:.2f} ms CPU per robot-hour, "
            f"{r.fields} fields computed{loaded}, cache {r.cache_bytes / MIB:.1f} MiB, "
            f"digest {r.digest}"
        )
    p50, p95 = quantiles_ms(r.latencies)
    print(
        f"{label} {policy_name} decision latency: p50 {p50:.3f} ms, p95 {p95:.3f} ms "
        f"({len(r.latencies)} decisions)"
    )


def sizes(args: argparse.Namespace, store_dir: str) -> dict[str, float]:
    """Every size's lines; returns greedy CPU per robot-hour by size (and, for yard512, by
    store state: ``yard512 store off``, ``yard512 cold store``; ``yard512``: its one warm run,
    which :func:`main` replaces by the median of the rounds' runs)."""
    per_hour: dict[str, float] = {}
    for name, robots in SIZES:
        sc = scenario(name, robots, args.hours)
        label = f"{name} ({robots} robots)"
        cpu, peak = build(sc)
        station = build_station(sc, field_store=None)
        points = len(station.points)
        print(
            f"{label}: {points} points, {len(station.docks)} docks, "
            f"{station.grid.height} x {station.grid.width} cells"
        )
        print(f"{label} station build: {cpu:.3f} s CPU, peak traced {peak / MIB:.1f} MiB")
        stored = station.grid.height * station.grid.width >= STORE_MIN_CELLS
        routing_hours = (args.routing_hours or 0.1) if robots >= 100 else 1.0
        if args.quick:
            routing_hours = args.routing_hours if robots >= 100 else 0.25
        spans = {"greedy": args.hours, "routing": routing_hours, "dtppo": args.dtppo_hours}
        for policy_name, hours in spans.items():
            sc_p = scenario(name, robots, hours)
            if policy_name == "greedy" and stored:
                for state, where in (("store off", None), ("cold store", store_dir)):
                    r = run(sc_p, policy_name, where)
                    print_run(label, policy_name, hours, r, state)
                    per_hour[f"{name} {state}"] = r.per_robot_hour
            where = store_dir if stored else None
            state = "warm store" if stored else "no store"
            # yard512's warm greedy runs again in every round (rounds())
            repeats = args.repeats if policy_name == "greedy" and not stored else 1
            figures = []
            for i in range(repeats):
                r = run(sc_p, policy_name, where)
                tag = f"{state}, run {i + 1} of {repeats}" if repeats > 1 else state
                print_run(label, policy_name, hours, r, tag)
                figures.append(r.per_robot_hour)
            if policy_name == "greedy":
                per_hour[name] = statistics.median(figures)
                if repeats > 1:
                    print(
                        f"{label} greedy {hours:g} h ({state}): median "
                        f"{per_hour[name] * 1e3:.2f} ms CPU per robot-hour of {repeats} runs"
                    )
    return per_hour


if __name__ == "__main__":
    main()
