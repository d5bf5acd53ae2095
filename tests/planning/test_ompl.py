"""OMPL adapter: collision-free with the margin, exact endpoints, repeatable per seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planning import PLANNERS, Cell, ClearanceChecker, OccupancyGrid, OmplPlanner, astar, read_map

MARGIN = 0.2


@pytest.fixture(scope="module")
def room(data_dir):
    return read_map(data_dir / "room-32-32-4.map")


def _queries(grid, n, seed=7):
    rng = np.random.default_rng(seed)
    free = np.argwhere(grid.passable)
    out = []
    while len(out) < n:
        a, b = (Cell(*map(int, free[i])) for i in rng.choice(len(free), 2, replace=False))
        if astar(grid, a, b) is not None:
            out.append((a, b))
    return out


def _assert_clear(grid, path, margin=MARGIN):
    check = ClearanceChecker(grid, margin)
    for x, y in path.waypoints.tolist():  # every interpolated state
        assert check.point_ok(x, y)
        assert grid.is_free(grid.cell_at_xy(x, y))
    assert check.path_ok(path.waypoints)  # and every segment between them, exactly
    dense = path.positions_at(np.linspace(0, path.length_m, 2000))
    assert all(check.point_ok(x, y) for x, y in dense.tolist())


CASES = [  # (map, planner, iterations): the tree planners' budgets keep the run short
    ("room-32-32-4.map", "RRTConnect", None),
    ("den312d.map", "RRTConnect", None),
    ("random-32-32-10.map", "RRTstar", 1200),
    ("room-32-32-4.map", "PRMstar", 1000),
]


@pytest.mark.parametrize(("map_name", "name", "iters"), CASES)
def test_paths_clear_endpoints_and_repeat(data_dir, map_name, name, iters):
    grid = read_map(data_dir / map_name)
    planner = OmplPlanner(grid, name, margin_m=MARGIN, seed=3, max_iterations=iters)
    again = OmplPlanner(grid, name, margin_m=MARGIN, seed=3, max_iterations=iters)
    for a, b in _queries(grid, 3 if name == "RRTConnect" else 2):
        p = planner.plan(a, b)
        assert p is not None, (name, a, b)
        assert p.start == grid.cell_center_xy(a) and p.end == grid.cell_center_xy(b)
        _assert_clear(grid, p)
        exact = astar(grid, a, b).length_m
        assert math.dist(p.start, p.end) - 1e-9 <= p.length_m <= 1.5 * exact
        q = again.plan(a, b)
        assert np.array_equal(p.waypoints, q.waypoints)
        assert np.array_equal(planner.plan(a, b).waypoints, p.waypoints)  # same object too


def test_all_planners_known():
    assert set(PLANNERS) == {name for _, name, _ in CASES}


def test_seed_changes_the_path(room):
    a, b = _queries(room, 1)[0]
    p3 = OmplPlanner(room, seed=3).plan(a, b)
    p4 = OmplPlanner(room, seed=4).plan(a, b)
    assert not np.array_equal(p3.waypoints, p4.waypoints)


def test_unreachable_and_blocked_return_none():
    grid = OccupancyGrid.from_strings(["....@....", "....@....", "....@...."])
    planner = OmplPlanner(grid, max_iterations=300)
    assert planner.plan(Cell(1, 1), Cell(1, 7)) is None
    assert planner.plan(Cell(1, 4), Cell(1, 1)) is None
    assert OmplPlanner(grid, "PRMstar", max_iterations=100).plan(Cell(1, 1), Cell(1, 7)) is None


def test_margin_too_wide_for_a_corridor_gives_none():
    grid = OccupancyGrid.from_strings(["@@@@@", ".....", "@@@@@"])
    assert OmplPlanner(grid, margin_m=0.2).plan(Cell(1, 0), Cell(1, 4)) is not None
    assert OmplPlanner(grid, margin_m=0.45).plan(Cell(1, 0), Cell(1, 4)) is None


def test_smooth_keeps_ends_clear_and_repeats(room):
    planner = OmplPlanner(room, margin_m=MARGIN, seed=1)
    for a, b in _queries(room, 3, seed=11):
        grid_path = astar(room, a, b)
        s = planner.smooth(grid_path)
        assert s.start == grid_path.start and s.end == grid_path.end
        _assert_clear(room, s)
        assert s.length_m <= grid_path.length_m * 1.001
        assert np.array_equal(planner.smooth(grid_path).waypoints, s.waypoints)


def test_bad_planner_name(room):
    with pytest.raises(ValueError, match="planner must be one of"):
        OmplPlanner(room, "Dijkstra")
