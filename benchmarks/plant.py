"""Plant benchmark: the SimPy plant against bare SimPy, simulated time per wall second, memory.

Run from the repository root::

    python benchmarks/plant.py [--quick] [--profile]

All figures come from one run, one figure a line:

1. Events per second of the plant (greedy policy, ``gas_station``, default horizon, seeds 1,
   2, ... until the runs took 1 s, 0.2 s with ``--quick``), counted as SimPy events processed,
   with the trace streamed to a file, its digest and the online metrics fold (a long run's way);
   then the same without any trace output (records are still built: nobody writes, hashes or
   folds them). Against each, bare SimPy: one run of 16,000 events right after each plant
   run, so that both are timed in the same seconds (this machine's speed moves by up to 2x
   between minutes), each a few processes yielding ``env.timeout`` with exponential delays.
   Then the trace output alone: the records of those runs replayed through their
   construction, a streaming recorder and the fold, each as the rate the plant would reach
   if it did only that. With the untraced plant's, these rates add up as reciprocals
   (costs): 1 / traced ratio is about 1 / untraced + 1 / all three. A replay of few records
   (``--quick``) runs in warm caches and is faster than the trace output in a run.
2. Simulated seconds per wall second on ``gas_station`` (the runs of 1.) and on 24 h of
   ``gas_station_complex`` with 20 robots, trace streamed to a temporary file.
3. Peak traced memory (tracemalloc) of 1, 3, 10 and 30-day runs of ``gas_station`` with the
   trace streamed to disk, what is left after the run and after a full ``gc.collect()``, the
   trace file size, and the allocation sites that grew most between the shortest and the
   longest run.

The last line is ``ratio: <plant events/s / bare SimPy events/s>``. ``--quick`` shrinks
everything to a few seconds (the smoke test); ``--profile`` prints the cProfile top entries of
the plant runs of 1. to stderr.

``--instructions`` prints instead what does not depend on the machine's load: the instructions
(valgrind's callgrind, ``Ir``) per SimPy event of the plant runs of 1. (seeds 1-3, each on a
warmed station, after one warm-up run) and of the bare model with as many events, each counted
in a child process under valgrind with ``PYTHONHASHSEED=0`` (dict layouts change the count by a
few per cent otherwise), only inside the runs (``--toggle-collect`` on the C function
``functools_reduce`` that the child calls them through). It ends with
``instructions ratio: <bare Ir per event / plant Ir per event>``: the same count twice on the
same machine and Python, but not a time (the plant retires fewer instructions per cycle than
the bare loop, so its ratio by CPU time is lower). ``--cache-sim`` adds callgrind's cache and
branch simulation: L1 data read misses and mispredicted branches per event, which show why.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import functools
import gc
import io
import os
import pstats
import random
import re
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import dataclass
from pathlib import Path as FsPath

import simpy

ROOT = FsPath(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from desim.metrics import MetricsFold  # noqa: E402 - after the sys.path line
from desim.policy import make_policy  # noqa: E402
from desim.scenario import Scenario, load_scenario, with_overrides  # noqa: E402
from desim.sim import Simulation  # noqa: E402
from desim.station import StationMap, build_station  # noqa: E402
from desim.trace import Recorder  # noqa: E402

MIB = 1024 * 1024
BARE_PROCESSES = 8  # about as many processes as the plant keeps alive (robots, arrivals)
# events of the bare run beside each plant run: it takes about as long as one (at a few
# thousand events and more, the bare rate no longer depends on the count)
BARE_EVENTS = 16_000


def events_processed(env: simpy.Environment) -> int:
    """SimPy events processed so far: every event is pushed on the heap with the next id of
    ``env._eid`` and each ``step()`` pops one, so processed = scheduled - still queued.
    (Reading the counter uses up one id, harmless once the run is over.)"""
    return next(env._eid) - len(env._queue)


@dataclass
class PlantRun:
    wall_s: float
    cpu_s: float
    events: int
    records: int
    sim_s: float
    trace_bytes: int


def run_plant(
    sc: Scenario, seed: int, station: StationMap, trace: FsPath | None, traced: bool = True
) -> PlantRun:
    """One greedy run to the horizon. ``traced``: stream the trace to ``trace`` with its digest
    and fold the metrics online; otherwise a recorder that keeps, writes and hashes nothing.
    Timed: building the Simulation (on a station built beforehand), the run, closing the
    recorder and the metrics."""
    t0, c0 = time.perf_counter(), time.process_time()
    if traced:
        rec = Recorder(keep=False, path=trace, digest=True)
        fold = MetricsFold()
        rec.listen(fold.feed)
    else:
        rec = Recorder(keep=False, path=None, digest=False)
    sim = Simulation(sc, seed=seed, recorder=rec, station=station)
    policy = make_policy("greedy", sc)
    policy.reset(seed)
    sim.run(policy)
    rec.close()
    if traced:
        fold.result()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    size = trace.stat().st_size if traced and trace is not None else 0
    return PlantRun(wall, cpu, events_processed(sim.env), rec.count, sim.now, size)


def ready_station(sc: Scenario) -> StationMap:
    """A station with every distance field the plant can read already computed (each point's
    and dock's, and the nearest-dock table). ``build_station`` computes fields on first use;
    before it did, it computed all of them, and this benchmark built its stations outside
    the timing to time the plant, not the station. Warming them keeps that definition: the
    per-event figures do not depend on which fields a run happens to need first."""
    station = build_station(sc)
    station.distances.precompute([p.cell for p in station.points] + list(station.docks))
    station.dock_distance(station.docks[0])
    return station


def run_plant_seeds(
    sc: Scenario,
    tmp: FsPath,
    min_wall: float,
    min_runs: int,
    traced: bool,
    bare: list[tuple[float, float, int]] | None = None,
) -> list[PlantRun]:
    """Seeds 1, 2, ... until the runs took ``min_wall`` seconds and there are ``min_runs``.

    Each run gets a station of its own, built and warmed outside the timing
    (:func:`ready_station`): its caches (single distance values) fill as a run goes, so
    sharing one would make every run faster than the one before it. ``bare``: after each
    plant run, a bare SimPy run of ``BARE_EVENTS`` events is appended to it (wall s, CPU s,
    events), so that the two are timed in the same seconds."""
    runs: list[PlantRun] = []
    while sum(r.wall_s for r in runs) < min_wall or len(runs) < min_runs:
        seed = len(runs) + 1
        station = ready_station(sc)
        runs.append(run_plant(sc, seed, station, tmp / f"plant_{seed}.jsonl", traced))
        if bare is not None:
            done = bare_simpy(BARE_EVENTS, BARE_PROCESSES, seed=len(bare) + 1)
            if done[2] != BARE_EVENTS:
                raise AssertionError(f"bare model processed {done[2]} events, not {BARE_EVENTS}")
            bare.append(done)
    return runs


def bare_simpy(n_events: int, n_procs: int, seed: int) -> tuple[float, float, int]:
    """Bare SimPy processing ``n_events`` events: ``n_procs`` processes yielding exponential
    timeouts (each process also costs its start and its end event).
    Returns (wall s, CPU s, events processed)."""
    timeouts = n_events - 2 * n_procs
    if timeouts < n_procs:
        raise ValueError(f"{n_events} events are too few for {n_procs} bare processes")

    def proc(env: simpy.Environment, n: int, rng: random.Random):
        for _ in range(n):
            yield env.timeout(rng.expovariate(1.0))

    t0, c0 = time.perf_counter(), time.process_time()
    env = simpy.Environment()
    for i in range(n_procs):
        n = timeouts // n_procs + (1 if i < timeouts % n_procs else 0)
        env.process(proc(env, n, random.Random(seed * 1000 + i)))
    env.run()
    return time.perf_counter() - t0, time.process_time() - c0, events_processed(env)


def bench_events(sc: Scenario, tmp: FsPath, args: argparse.Namespace) -> float:
    """Section 1 and the gas_station part of section 2; returns plant rate / bare rate."""
    bare: list[tuple[float, float, int]] = []
    runs = run_plant_seeds(sc, tmp, args.min_wall, 3, traced=True, bare=bare)
    wall = sum(r.wall_s for r in runs)
    events = sum(r.events for r in runs)
    records = sum(r.records for r in runs)
    plant_rate = events / wall
    cpu = sum(r.cpu_s for r in runs)
    print(
        f"plant: {events} SimPy events, {records} trace records in {len(runs)} runs "
        f"(seeds 1-{len(runs)}) of {wall:.3f} s wall, {cpu:.3f} s CPU"
    )
    print(f"plant events/s: {plant_rate:.0f}")
    print(f"plant events per CPU-s: {events / cpu:.0f}")
    print(f"plant trace records/s: {records / wall:.0f}")

    q_bare: list[tuple[float, float, int]] = []
    quiet = run_plant_seeds(sc, tmp, args.min_wall, 3, traced=False, bare=q_bare)
    q_wall = sum(r.wall_s for r in quiet)
    q_events, q_cpu = sum(r.events for r in quiet), sum(r.cpu_s for r in quiet)
    print(f"plant events/s without trace output: {q_events / q_wall:.0f}")
    print(f"plant events per CPU-s without trace output: {q_events / q_cpu:.0f}")

    # bare SimPy ran right after each plant run (the machine's speed moves between seconds)
    bare_rate = sum(b[2] for b in bare) / sum(b[0] for b in bare)
    bare_cpu_rate = sum(b[2] for b in bare) / sum(b[1] for b in bare)
    q_bare_cpu_rate = sum(b[2] for b in q_bare) / sum(b[1] for b in q_bare)
    print(
        f"bare SimPy events/s: {bare_rate:.0f} ({len(bare)} runs of {BARE_EVENTS} events, "
        f"{BARE_PROCESSES} processes, each right after a plant run)"
    )
    print(f"bare SimPy events per CPU-s: {bare_cpu_rate:.0f}")
    print(f"ratio by CPU time: {events / cpu / bare_cpu_rate:.3f}")
    print(
        f"ratio by CPU time without trace output: {q_events / q_cpu / q_bare_cpu_rate:.3f} "
        f"(bare SimPy {q_bare_cpu_rate:.0f} events per CPU-s beside these runs)"
    )
    trace_alone(sc, len(runs), events, bare_cpu_rate, tmp, args.min_wall / 4)
    sim_s = sum(r.sim_s for r in runs)
    print(
        f"gas_station {sc.horizon.horizon_slots} slots x {sc.horizon.slot_s:g} s: "
        f"{sim_s / wall:.0f} sim-s/wall-s ({runs[0].wall_s * 1000:.1f} ms for seed 1)"
    )
    if args.profile:
        profile_plant(sc, tmp, len(runs))
    return plant_rate / bare_rate


def trace_alone(
    sc: Scenario, n_runs: int, events: int, bare_cpu_rate: float, tmp: FsPath, min_cpu: float
) -> None:
    """What the trace output costs by itself, as the rate the plant would reach if it did
    nothing else: the records of the runs of 1. (seeds 1-``n_runs``, kept by a second, untimed
    run of each, on one shared station: the records do not depend on it) replayed through
    their construction, a streaming :class:`Recorder` (writers,
    file, SHA-256) and the metrics fold, each repeated until it took ``min_cpu`` of CPU.
    Printed as ``events / CPU s`` of the replay over bare SimPy's events per CPU second: its
    reciprocal is what the trace output costs an event, in bare SimPy events."""
    kept: list[list] = []
    station = build_station(sc)
    for seed in range(1, n_runs + 1):
        rec = Recorder(keep=True, path=None, digest=False)
        sim = Simulation(sc, seed=seed, recorder=rec, station=station)
        policy = make_policy("greedy", sc)
        policy.reset(seed)
        sim.run(policy)
        kept.append(rec.events)
    values = [
        [(type(r), tuple(getattr(r, f.name) for f in dataclasses.fields(r))) for r in rs]
        for rs in kept
    ]

    def construct() -> None:
        for rs in values:
            for cls, args in rs:
                cls(*args)

    def record() -> None:
        for rs in kept:
            rec = Recorder(keep=False, path=tmp / "alone.jsonl", digest=True)
            for r in rs:
                rec.emit(r)
            rec.close()

    def fold() -> None:
        for rs in kept:
            f = MetricsFold()
            for r in rs:
                f.feed(r)
            f.result()

    total = 0.0
    for label, fn in (
        ("records built", construct),
        ("recorder (writers, file, digest)", record),
        ("metrics fold", fold),
    ):
        n, c0 = 0, time.process_time()
        while n == 0 or time.process_time() - c0 < min_cpu:
            fn()
            n += 1
        share = (time.process_time() - c0) / n / events  # CPU s per plant event
        total += share
        print(f"trace output alone, {label}: {1 / share / bare_cpu_rate:.3f} of bare SimPy's rate")
    print(
        f"trace output alone, all three: {1 / total / bare_cpu_rate:.3f} of bare SimPy's rate "
        f"({sum(map(len, kept))} records of {n_runs} runs replayed)"
    )


def profile_plant(sc: Scenario, tmp: FsPath, n_runs: int) -> None:
    """cProfile of the same plant runs, top entries by cumulative and by own time, to stderr."""
    stations = [ready_station(sc) for _ in range(n_runs)]
    prof = cProfile.Profile()
    prof.enable()
    for seed, station in enumerate(stations, 1):
        run_plant(sc, seed, station, tmp / "profile.jsonl")
    prof.disable()
    out = io.StringIO()
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("cumulative").print_stats(15)
    stats.sort_stats("tottime").print_stats(10)
    print(out.getvalue(), file=sys.stderr)


def bench_complex(tmp: FsPath, slots: int) -> None:
    """Section 2: a day (``slots`` of 60 s) of gas_station_complex with 20 robots."""
    sc = with_overrides(
        load_scenario("gas_station_complex"),
        **{"robots.count": 20, "horizon.horizon_slots": slots},
    )
    t0 = time.perf_counter()
    station = ready_station(sc)
    print(f"station build gas_station_complex (fields included): {time.perf_counter() - t0:.3f} s")
    run = run_plant(sc, 1, station, tmp / "complex.jsonl")
    print(
        f"gas_station_complex 20 robots {slots} slots x {sc.horizon.slot_s:g} s: "
        f"{run.sim_s / run.wall_s:.0f} sim-s/wall-s ({run.wall_s:.3f} s wall, "
        f"{run.cpu_s:.3f} s CPU, {run.events} events, {run.records} records, "
        f"trace {run.trace_bytes / MIB:.2f} MiB)"
    )


@dataclass
class MemoryRun:
    days: float
    peak: int
    left: int
    live: int
    trace_bytes: int
    records: int
    wall_s: float
    snapshot: tracemalloc.Snapshot


def memory_run(base: Scenario, days: float, trace: FsPath) -> MemoryRun:
    """Traced memory of one greedy run of ``days`` with the trace streamed to ``trace``.

    The station is built and warmed (:func:`ready_station`) just before tracing starts: its
    distance fields do not depend on the horizon, but what its caches gain during the run is
    counted. ``left``: traced memory still
    allocated after the run (the plant is still referenced); ``live``: the same after
    ``gc.collect()``, which also empties CPython's free lists of small objects, less the
    snapshot kept for :func:`bench_memory`."""
    sc = with_overrides(base, **{"horizon.horizon_slots": round(days * 1440)})
    station = ready_station(sc)
    gc.collect()
    tracemalloc.start()
    t0 = time.perf_counter()
    rec = Recorder(keep=False, path=trace, digest=True)
    fold = MetricsFold()
    rec.listen(fold.feed)
    sim = Simulation(sc, seed=1, recorder=rec, station=station)
    policy = make_policy("greedy", sc)
    policy.reset(1)
    sim.run(policy)
    rec.close()
    fold.result()
    wall = time.perf_counter() - t0
    left, peak = tracemalloc.get_traced_memory()
    snapshot = tracemalloc.take_snapshot()  # before gc: it shows what the free lists hold
    gc.collect()
    live = tracemalloc.get_traced_memory()[0] - _tracemalloc_own_bytes()
    tracemalloc.stop()
    return MemoryRun(days, peak, left, live, trace.stat().st_size, rec.count, wall, snapshot)


def _tracemalloc_own_bytes() -> int:
    """Traced bytes held by tracemalloc's own snapshots (taken while tracing, so traced)."""
    own = tracemalloc.take_snapshot().filter_traces(
        [tracemalloc.Filter(True, tracemalloc.__file__)]
    )
    return sum(stat.size for stat in own.statistics("filename"))


def bench_memory(base: Scenario, tmp: FsPath, days: list[float]) -> None:
    """Section 3: peak memory against horizon, and what grew between the shortest and longest."""
    runs = [memory_run(base, d, tmp / "memory.jsonl") for d in days]
    for m in runs:
        print(
            f"memory {m.days:g} d: peak {m.peak / MIB:.2f} MiB, left after run "
            f"{m.left / MIB:.2f} MiB, live after gc {m.live / MIB:.2f} MiB, trace "
            f"{m.trace_bytes / MIB:.1f} MiB ({m.records} records, {m.wall_s:.1f} s traced)"
        )
    first, last = runs[0], runs[-1]
    print(f"memory peak ratio {last.days:g} d / {first.days:g} d: {last.peak / first.peak:.2f}")
    print(f"memory live ratio {last.days:g} d / {first.days:g} d: {last.live / first.live:.2f}")
    top = last.snapshot.filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    base_snap = first.snapshot.filter_traces([tracemalloc.Filter(False, tracemalloc.__file__)])
    grown = sorted(top.compare_to(base_snap, "lineno"), key=lambda s: s.size_diff, reverse=True)
    for stat in grown[:3]:
        frame = stat.traceback[0]
        where = FsPath(frame.filename)
        if where.is_relative_to(ROOT):
            where = where.relative_to(ROOT)
        print(
            f"memory growth {last.days:g} d vs {first.days:g} d at {where}:{frame.lineno}: "
            f"{stat.size_diff / 1024:+.0f} KiB ({stat.count_diff:+d} blocks)"
        )


INSTRUCTION_SEEDS = 3


def _counted_child(what: str) -> None:
    """The workload of one ``--instructions`` child (run under valgrind): the plant runs or
    the bare model, called through ``functools.reduce`` so that only they are counted; prints
    the events processed."""
    sc = load_scenario("gas_station")
    events = [0]
    if what == "plant":
        stations = [ready_station(sc) for _ in range(INSTRUCTION_SEEDS + 1)]
        with tempfile.TemporaryDirectory(prefix="gastwin-bench-") as tmp_name:
            trace = FsPath(tmp_name) / "plant.jsonl"
            run_plant(sc, 99, stations.pop(), trace)  # warm-up: compiled kernels loaded

            def one(acc: int, seed: int) -> int:
                run = run_plant(sc, seed, stations[seed - 1], trace)
                events[0] += run.events
                return acc

            functools.reduce(one, range(1, INSTRUCTION_SEEDS + 1), 0)
    else:
        n = int(what.split(":")[1])
        bare_simpy(n, BARE_PROCESSES, seed=99)  # warm-up

        def bare(acc: int, seed: int) -> int:
            events[0] += bare_simpy(n, BARE_PROCESSES, seed)[2]
            return acc

        functools.reduce(bare, range(1, INSTRUCTION_SEEDS + 1), 0)
    print(f"events {events[0]}")


# callgrind's names of what --cache-sim shows beside Ir: L1 data read misses, mispredicted
# conditional and indirect branches
_SIMULATED = {
    "D1mr": "L1 data read misses",
    "Bcm": "conditional branches mispredicted",
    "Bim": "indirect branches mispredicted",
}


def _count_instructions(what: str, cache_sim: bool = False) -> tuple[dict[str, int], int]:
    """(callgrind's totals by event name, SimPy events) of ``_counted_child(what)``; with
    ``cache_sim`` its cache and branch simulation too."""
    with tempfile.TemporaryDirectory(prefix="gastwin-cg-") as tmp_name:
        out_file = FsPath(tmp_name) / "cg.out"
        cmd = [
            "valgrind",
            "--tool=callgrind",
            "--collect-atstart=no",
            "--toggle-collect=functools_reduce",
            *(["--cache-sim=yes", "--branch-sim=yes"] if cache_sim else []),
            f"--callgrind-out-file={out_file}",
            sys.executable,
            str(FsPath(__file__).resolve()),
            "--_counted-child",
            what,
        ]
        env = {**os.environ, "PYTHONHASHSEED": "0"}
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
        text = out_file.read_text() if out_file.exists() else ""
    names = re.search(r"^events: (.+)$", text, re.MULTILINE)
    totals = re.search(r"^totals: (.+)$", text, re.MULTILINE)
    events = re.search(r"^events (\d+)", out.stdout, re.MULTILINE)
    counts = (
        dict(zip(names.group(1).split(), map(int, totals.group(1).split()), strict=False))
        if names and totals
        else {}
    )
    if events is None or counts.get("Ir", 0) == 0:
        raise RuntimeError(f"callgrind counted nothing for {what}: {out.stderr[-300:]}")
    return counts, int(events.group(1))


def bench_instructions(cache_sim: bool = False) -> None:
    """``--instructions``: Ir per SimPy event of the plant and of bare SimPy (see the module);
    ``cache_sim``: also the simulated cache misses and branch mispredictions per event."""
    if shutil.which("valgrind") is None:
        raise SystemExit("--instructions needs valgrind (Debian's valgrind package)")
    try:
        plant, ev_plant = _count_instructions("plant", cache_sim)
    except RuntimeError as err:  # e.g. a Python built without the symbol to toggle on
        print(f"plant.py --instructions: {err}", file=sys.stderr)
        raise SystemExit(3) from None
    per_plant = plant["Ir"] / ev_plant
    print(f"plant: {ev_plant} SimPy events (seeds 1-{INSTRUCTION_SEEDS}), {per_plant:.0f} Ir/event")
    bare, ev_bare = _count_instructions(f"bare:{ev_plant // INSTRUCTION_SEEDS}", cache_sim)
    per_bare = bare["Ir"] / ev_bare
    print(f"bare SimPy: {ev_bare} events, {per_bare:.0f} Ir/event")
    for key, label in _SIMULATED.items():
        if key in plant and key in bare:
            print(
                f"{label} per event: plant {plant[key] / ev_plant:.0f}, bare "
                f"{bare[key] / ev_bare:.0f}; per 1000 Ir: plant "
                f"{1000 * plant[key] / plant['Ir']:.1f}, bare {1000 * bare[key] / bare['Ir']:.1f}"
            )
    print(f"instructions ratio: {per_bare / per_plant:.4f}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few seconds: short runs, short days")
    p.add_argument("--profile", action="store_true", help="cProfile the plant runs (stderr)")
    p.add_argument(
        "--instructions",
        action="store_true",
        help="instructions per event of the plant and of bare SimPy (callgrind), not times",
    )
    p.add_argument(
        "--cache-sim",
        action="store_true",
        help="with --instructions: callgrind's cache and branch simulation too (slower)",
    )
    p.add_argument("--_counted-child", dest="counted_child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.counted_child:
        _counted_child(args.counted_child)
        return
    if args.instructions:
        print(machine_line(f"SimPy {simpy.__version__}"))
        bench_instructions(args.cache_sim)
        return
    args.min_wall = 0.2 if args.quick else 1.0
    complex_slots = 120 if args.quick else 1440
    days = [0.125, 0.25] if args.quick else [1.0, 3.0, 10.0, 30.0]

    print(machine_line(f"SimPy {simpy.__version__}"))
    sc = load_scenario("gas_station")
    t0 = time.perf_counter()
    make_policy("greedy", sc)  # the registry's first use imports the plugins (agents, torch)
    print(f"policy registry first use: {time.perf_counter() - t0:.3f} s")
    t0 = time.perf_counter()
    build_station(sc)
    print(f"station build gas_station: {time.perf_counter() - t0:.3f} s")
    t0 = time.perf_counter()
    ready_station(sc)  # the first one also loads the compiled kernels (numba's cache)
    print(f"station build gas_station with its fields: {time.perf_counter() - t0:.3f} s")
    with tempfile.TemporaryDirectory(prefix="gastwin-bench-") as tmp_name:
        tmp = FsPath(tmp_name)
        ratio = bench_events(sc, tmp, args)
        bench_complex(tmp, complex_slots)
        bench_memory(sc, tmp, days)
    print(f"ratio: {ratio:.3f}")


if __name__ == "__main__":
    main()
