#!/usr/bin/env python3
"""Generate the ``scale`` scenario family: large MovingAI-style station yards.

Writes (from a fixed seed, so the output is the same on every run)

    desim/data/maps/yard512.map             512 x 512 cells (1 m)
    desim/data/scenarios/yard512.toml       1,000 points, 40 docks, 100 robots, chi = 7.5/min
    desim/data/maps/yard256.map             256 x 256 cells
    desim/data/scenarios/yard256.toml       250 points, 10 docks, 25 robots, chi = 1.875/min

A yard is a fenced square cut into plots by a lattice of access roads; each plot holds
equipment blocks (rectangles of blocked cells with a free margin around each, so the yard stays
one connected area) and a few of them a no-go zone. Inspection points and docks are drawn by
the scenario's ``layout`` stream from the largest connected component, as for any MovingAI map
(``desim.station``). The task mix and robots are those of ``gas_station``; the rate scales with
the fleet (chi = 0.075 per robot per minute), which puts the offered load near 1.1.

Run ``python tools/make_scale.py`` from the repository root; ``--check`` only verifies that
the shipped files are what the script writes (exit status 1 if not).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from planning import OccupancyGrid, largest_component  # noqa: E402
from planning.movingai import write_map  # noqa: E402

MAPS = REPO / "desim" / "data" / "maps"
SCENARIOS = REPO / "desim" / "data" / "scenarios"
SEED = 20261215


@dataclass(frozen=True)
class Yard:
    name: str
    size: int  # cells a side
    plot: int  # plot pitch (cells), roads included
    road: int  # road width (cells)
    points: int
    docks: int
    robots: int


YARDS = (
    Yard("yard512", 512, 64, 6, 1000, 40, 100),
    Yard("yard256", 256, 64, 6, 250, 10, 25),
)


def draw_yard(y: Yard, seed: int) -> np.ndarray:
    """(size, size) bool array of passable cells."""
    rng = np.random.default_rng([seed, y.size])
    free = np.ones((y.size, y.size), dtype=bool)
    free[0, :] = free[-1, :] = free[:, 0] = free[:, -1] = False  # the fence
    for r0 in range(1, y.size - 1, y.plot):
        for c0 in range(1, y.size - 1, y.plot):
            # the plot proper, inside the roads on its north and west sides
            top, left = r0 + y.road, c0 + y.road
            bottom, right = min(r0 + y.plot, y.size - 1), min(c0 + y.plot, y.size - 1)
            _fill_plot(free, rng, top, left, bottom, right)
    return free


def _fill_plot(free: np.ndarray, rng: np.random.Generator, top, left, bottom, right) -> None:
    """Equipment blocks on a grid of 12-cell slots inside the plot, one block of 4-10 cells a
    side per slot (a fifth of the slots stay open gravel), at least one free cell between a
    block and its slot's edge."""
    slot = 12
    for r in range(top, bottom - slot + 1, slot):
        for c in range(left, right - slot + 1, slot):
            if rng.random() < 0.2:
                continue
            h, w = (int(v) for v in rng.integers(4, 11, size=2))
            dr, dc = int(rng.integers(1, slot - h)), int(rng.integers(1, slot - w))
            free[r + dr : r + dr + h, c + dc : c + dc + w] = False


def scenario_text(y: Yard) -> str:
    chi = 0.075 * y.robots
    return f'''name = "{y.name}"
description = "{y.size} x {y.size} m yard (tools/make_scale.py), {y.points} points, {y.docks} docks, {y.robots} robots, chi = {chi:g}/min (the scale benchmark)"
seed = 0
policy = "greedy"

[station]
map = "{y.name}.map"
cell_m = 1.0
n_points = {y.points}
n_docks = {y.docks}
point_kinds = ["valve", "meter", "regulator", "filter", "compressor", "heater", "pipe_rack", "tank"]
field_cache_mib = 512.0

[station.equipment_weights]
compressor = 2.0
filter = 1.5
regulator = 1.5
valve = 1.5
meter = 1.2

[robots]
count = {y.robots}
speed_mps = 1.0
battery_wh = 500.0
move_wh_per_m = 0.05
idle_w = 10.0
charge_w = 250.0
reserve_frac = 0.15

[tasks]
routine_rate_per_min = {chi:g}
levels = 3
candidates = 8

[tasks.kinds.gauge_reading]
service_s = 300.0
inspect_wh = 1.0
priority = 1
equipment = ["meter", "regulator", "filter", "heater", "compressor", "valve", "tank"]

[tasks.kinds.thermal_scan]
service_s = 360.0
inspect_wh = 1.5
priority = 1
equipment = ["compressor", "heater", "regulator", "tank", "pipe_rack"]

[tasks.kinds.leak_sniffing]
service_s = 500.0
inspect_wh = 2.0
priority = 2
equipment = ["valve", "filter", "regulator", "compressor", "pipe_rack", "meter", "heater"]

[tasks.kinds.valve_check]
service_s = 460.0
inspect_wh = 3.0
priority = 2
equipment = ["valve", "meter", "filter", "pipe_rack", "tank"]

[tasks.emergent]
rate_per_min = {0.05 * y.robots / 4:g}
deadline_s = 900.0
service_s = 330.0
inspect_wh = 3.0

[faults]
repair_s = 600.0

[energy]
budget_wh_per_slot = {2.0 * y.robots / 4:g}

[lyapunov]
priority_weights = [1.0, 2.0, 4.0]
v = 1.0
reward_scale = 10.0

[horizon]
slot_s = 60.0
horizon_slots = 1440
'''


def render(y: Yard) -> tuple[str, str]:
    """(map text, scenario text) of ``y``."""
    grid = OccupancyGrid(draw_yard(y, SEED))
    main = largest_component(grid)
    grid = OccupancyGrid(main)  # cut-off pockets become blocked: every free cell is reachable
    tmp = MAPS / f".{y.name}.map.tmp"
    write_map(grid, tmp)
    text = tmp.read_text(encoding="ascii")
    tmp.unlink()
    return text, scenario_text(y)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="compare with the shipped files only")
    args = p.parse_args(argv)
    stale = []
    for y in YARDS:
        map_text, sc_text = render(y)
        for path, text in (
            (MAPS / f"{y.name}.map", map_text),
            (SCENARIOS / f"{y.name}.toml", sc_text),
        ):
            if args.check:
                if not path.is_file() or path.read_text(encoding="utf-8") != text:
                    stale.append(path)
            else:
                path.write_text(text, encoding="utf-8", newline="\n")
        free = map_text.count(".")
        print(f"{y.name}: {y.size} x {y.size}, {free} free cells ({free / y.size**2:.0%})")
    for path in stale:
        print(f"error: {path.relative_to(REPO)} differs from what tools/make_scale.py writes")
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
