"""Viewer benchmark: scene updates per second, and what the view costs the plant.

Run from the repository root::

    python benchmarks/viewer.py [--quick] [--seconds S]

No browser is needed: this measures the server side, where the plant, the frames and the
viser updates share one Python process (viser keeps every update for browsers that connect
later, so the work is done whether or not one is watching).

1. For 4, 20 and 50 robots on ``gas_station`` (a 30-day horizon so that no run ends, 300 open
   tasks loaded at the start so that hundreds of markers are drawn) at speed 60x: scene updates
   applied per second (the target is 20), the mean time to build a frame and to apply it, and
   the speed the plant kept (60x, unless its own work per decision is too slow for it).
2. The plant's own rate, simulated seconds per wall second, over the same first stretch of the
   same run (same seed, same trace), the plant thread unthrottled: once with the viewer
   attached (frames built and applied 20 times a second), once bare (no frames at all); the
   best of three alternating runs of each, since a busy machine only ever slows a run down.

The last line is ``ratio: <plant rate with viewer / plant rate without>``, the lowest of the
three fleet sizes (the view must not slow the plant by more than half: at least 0.5).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path as FsPath

import numpy as np

ROOT = FsPath(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from desim.scenario import Scenario, load_scenario, with_overrides  # noqa: E402
from web_viewer.app import LiveViewer  # noqa: E402
from web_viewer.live import LiveRunner  # noqa: E402

FLEETS = (4, 20, 50)
#: simulated span of the plant-rate runs: a few wall seconds each on a 2-core machine
SPANS_S = {4: 4 * 3600.0, 20: 3600.0, 50: 900.0}
OPEN_TASKS = 300
HORIZON_SLOTS = 30 * 24 * 60  # 30 days of 60 s slots


def scenario(robots: int) -> Scenario:
    return with_overrides(
        load_scenario("gas_station"),
        **{"robots.count": robots, "horizon.horizon_slots": HORIZON_SLOTS},
    )


def preload(runner: LiveRunner, n: int) -> None:
    """``n`` routine tasks waiting at the start, at points drawn from a fixed stream."""
    rng = np.random.default_rng(7)
    points = runner.plant.station.points
    for _ in range(n):
        p = points[int(rng.integers(len(points)))]
        runner.plant.add_task(p.id, p.task_kinds[int(rng.integers(len(p.task_kinds)))])


class Timed:
    """Wraps a callable, summing its wall time."""

    def __init__(self, fn):
        self.fn, self.calls, self.total_s = fn, 0, 0.0

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.total_s += time.perf_counter() - t0
            self.calls += 1

    @property
    def mean_ms(self) -> float:
        return 1000.0 * self.total_s / self.calls if self.calls else math.nan


def run_viewer(robots: int, speed: float, seconds: float, tasks: int) -> dict[str, float]:
    """A live viewer (no browser) for ``seconds`` of wall time at ``speed``."""
    runner = LiveRunner(scenario(robots), "greedy", 1, speed=speed)
    preload(runner, tasks)
    viewer = LiveViewer(runner, "127.0.0.1", 0)
    build, apply = Timed(runner.frame), Timed(viewer.scene.apply)
    runner.frame, viewer.scene.apply = build, apply  # type: ignore[method-assign]
    t0_sim = runner.plant.now
    viewer.start()
    start = time.perf_counter()
    time.sleep(seconds)
    wall = time.perf_counter() - start
    sim = runner.plant.now - t0_sim
    updates = viewer.scene.applied
    viewer.stop()
    return {
        "updates_per_s": updates / wall,
        "build_ms": build.mean_ms,
        "apply_ms": apply.mean_ms,
        "plant_x": sim / wall,
        "markers": float(len(runner.last_frame.tasks)) if runner.last_frame else 0.0,
    }


def plant_rate(robots: int, span_s: float, tasks: int, viewer: bool) -> float:
    """Simulated seconds per wall second to run the plant through its first ``span_s``
    seconds as fast as it goes, with the viewer attached or bare (no frames at all). Both
    runs do exactly the same plant work (same seed, same trace)."""
    sc = with_overrides(scenario(robots), **{"horizon.horizon_slots": int(span_s // 60)})
    runner = LiveRunner(sc, "greedy", 1, speed=math.inf, frame_hz=20.0 if viewer else 0.0)
    preload(runner, tasks)
    view = LiveViewer(runner, "127.0.0.1", 0) if viewer else None
    start = time.perf_counter()
    if view is not None:
        view.start()
    else:
        runner.start()
    while not runner.plant.finished:
        time.sleep(0.005)
    wall = time.perf_counter() - start
    if view is not None:
        view.stop()
    else:
        runner.stop()
    return runner.plant.now / wall


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="short runs, 40 open tasks (smoke test)")
    p.add_argument("--seconds", type=float, default=8.0, help="wall seconds per measurement")
    args = p.parse_args()
    seconds = 2.0 if args.quick else args.seconds
    tasks = 40 if args.quick else OPEN_TASKS
    repeats = 1 if args.quick else 3
    import viser

    print(machine_line(f"viser {viser.__version__}"))
    print(f"gas_station, greedy, seed 1, {tasks} open tasks at start, {seconds:g} s each")
    ratios = []
    for robots in FLEETS:
        live = run_viewer(robots, 60.0, seconds, tasks)
        print(
            f"{robots:>2} robots at 60x: {live['updates_per_s']:.1f} scene updates/s "
            f"(frame build {live['build_ms']:.2f} ms, apply {live['apply_ms']:.2f} ms, "
            f"{live['markers']:.0f} task markers), plant kept {live['plant_x']:.1f}x"
        )
        span = SPANS_S[robots] / (10 if args.quick else 1)
        # best of a few alternating runs: other processes on the machine only ever slow a run
        with_view = bare = 0.0
        for _ in range(repeats):
            with_view = max(with_view, plant_rate(robots, span, tasks, viewer=True))
            bare = max(bare, plant_rate(robots, span, tasks, viewer=False))
        ratios.append(with_view / bare)
        print(
            f"{robots:>2} robots, first {span / 60:.0f} min as fast as it goes (best of "
            f"{repeats}): plant "
            f"{with_view:,.0f} sim s/s with the viewer, {bare:,.0f} without, "
            f"ratio {with_view / bare:.2f}"
        )
    print(f"ratio: {min(ratios) if ratios else math.nan:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
