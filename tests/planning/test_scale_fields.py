"""Fields on demand within a byte budget, the fast descent and the vectorised simplification,
each checked against the cell-by-cell code they replace (kept here as the reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra

from planning import (
    Cell,
    DistanceCache,
    OccupancyGrid,
    Path,
    distance_field,
    kernels,
    path_from_field,
)
from planning.grid import MOVES, SQRT2
from tests.planning.strategies import free_cells, grids


def reference_descent(grid: OccupancyGrid, field: np.ndarray, start: Cell) -> list[Cell] | None:
    """The descent as it was written before the tables (one neighbour bit at a time)."""
    value = field.ravel().item
    w = grid.width
    u = start[0] * w + start[1]
    if math.isinf(value(u)):
        return None
    masks = grid.neighbour_mask_list
    steps = [
        (dr * w + dc, grid.cell_m * (SQRT2 if k >= 4 else 1.0)) for k, (dr, dc) in enumerate(MOVES)
    ]
    chain = [u]
    while value(u) != 0.0:
        best, best_v, m = math.inf, -1, masks[u]
        for k in range(8):
            if m >> k & 1:
                off, cost = steps[k]
                d = cost + value(u + off)
                if d < best:
                    best, best_v = d, u + off
        u = best_v
        chain.append(u)
    return [Cell(*divmod(i, w)) for i in chain]


def yard(seed: int, side: int = 40, density: float = 0.3) -> OccupancyGrid:
    return OccupancyGrid(np.random.default_rng(seed).random((side, side)) >= density)


@settings(max_examples=60, deadline=None)
@given(grid=grids(max_side=12), data=st.data())
def test_descent_gives_the_cells_of_the_reference(grid, data):
    cells = free_cells(grid)
    if not cells:
        return
    goal = data.draw(st.sampled_from(cells))
    start = data.draw(st.sampled_from(cells))
    field = distance_field(grid, goal)
    ref = reference_descent(grid, field, start)
    got = path_from_field(grid, field, start)
    if ref is None:
        assert got is None
        return
    assert list(got.cells) == ref
    old = Path.from_cells(grid, ref)
    assert np.array_equal(got.waypoints, old.waypoints)
    assert got.length_m == old.length_m  # bit for bit
    assert all(type(c) is Cell for c in got.cells)


def test_descent_on_a_cluttered_map_matches_the_reference():
    grid = yard(3, side=90, density=0.35)
    cells = free_cells(grid)
    rng = np.random.default_rng(1)
    for _ in range(20):
        goal, start = (Cell(*cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        field = distance_field(grid, goal)
        ref = reference_descent(grid, field, start)
        got = path_from_field(grid, field, start)
        assert (got is None) == (ref is None)
        if ref is not None:
            assert list(got.cells) == ref


def reference_simplified(path: Path, tol: float = 1e-9) -> np.ndarray:
    """The rule point by point (paths under three points are returned as they are)."""
    return path.waypoints if len(path) < 3 else path._simplified_loop(tol).waypoints


@settings(max_examples=200, deadline=None)
@given(
    pts=st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=12),
    scale=st.sampled_from([1.0, 0.5, 0.3, 1e-6]),
    jitter=st.sampled_from([0.0, 1e-12, 1e-9, 1e-3]),
    seed=st.integers(0, 1000),
)
def test_simplified_matches_the_point_by_point_rule(pts, scale, jitter, seed):
    """Repeats, reversals, near-collinear points (jitter around the tolerance)."""
    wp = np.array(pts, dtype=float) * scale
    wp += np.random.default_rng(seed).normal(0.0, jitter, wp.shape)
    path = Path.from_waypoints(wp)
    fast = path.simplified()
    assert np.array_equal(fast.waypoints, reference_simplified(path))


def test_simplified_grid_paths_and_prepended_starts():
    grid = yard(5, side=60, density=0.3)
    cache = DistanceCache(grid)
    cells = free_cells(grid)
    rng = np.random.default_rng(2)
    for _ in range(30):
        a, b = (Cell(*cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        path = cache.path(a, b)
        if path is None:
            continue
        for p in (path, path.prepend((path.start[0] + 0.3, path.start[1] + 0.1))):
            fast = p.simplified()
            assert np.array_equal(fast.waypoints, reference_simplified(p))
            assert fast.cells == p.cells
            assert abs(fast.length_m - p.length_m) <= 1e-9


def test_fields_are_computed_on_first_use_and_kept_within_the_budget():
    from planning.fields import ROW_EVERY

    grid = yard(7)
    kept_rows = -(-grid.height // ROW_EVERY) * grid.width * 8  # distances beside the codes
    one = grid.height * grid.width + kept_rows if kernels.NUMBA else grid.height * grid.width * 8
    cache = DistanceCache(grid, budget_bytes=3 * one)
    assert len(cache) == 0 and cache.nbytes == 0
    cells = [Cell(*c) for c in free_cells(grid)[:6]]
    first = {c: cache.field(c).copy() for c in cells}
    assert len(cache) == 3 and cache.nbytes <= 3 * one
    assert cache.cells() == cells[3:] and cache.evictions == 3
    cache.field(cells[3])  # a hit moves it to the back
    assert cache.cells() == [cells[4], cells[5], cells[3]]
    assert cache.hits == 1 and cache.misses == 6
    for c in cells:  # computed again after eviction: the very same values
        assert np.array_equal(cache.field(c), first[c])
    assert cache.nbytes <= 3 * one


def test_a_budget_below_one_field_keeps_the_newest():
    grid = yard(8, side=12)
    cache = DistanceCache(grid, budget_bytes=1)
    a, b = (Cell(*c) for c in free_cells(grid)[:2])
    fa = cache.field(a)
    assert a in cache
    cache.field(b)
    assert b in cache and a not in cache and len(cache) == 1
    assert np.array_equal(cache.field(a), fa)
    with pytest.raises(ValueError, match="budget"):
        DistanceCache(grid, budget_bytes=0)


def test_distance_reads_the_goal_field_whatever_is_cached():
    grid = yard(9)
    cells = [Cell(*c) for c in free_cells(grid)[:2]]
    a, b = cells
    cold = DistanceCache(grid)
    warm = DistanceCache(grid)
    warm.field(a)  # a's field cached: the answer still comes from b's
    assert cold.distance(a, b) == warm.distance(a, b) == float(distance_field(grid, b)[a])


def scipy_field(grid: OccupancyGrid, goal: Cell) -> np.ndarray:
    if not grid.passable[goal]:
        return np.full(grid.shape, np.inf)
    row = dijkstra(grid.csgraph(), directed=True, indices=grid.flat_index(goal))
    return row.reshape(grid.shape)


@settings(max_examples=80, deadline=None)
@given(
    grid=grids(max_side=14, cell_m=None),
    cell_m=st.sampled_from([1.0, 0.5, 0.3, 0.7, 2.0]),
    data=st.data(),
)
def test_cache_values_paths_and_fields_are_scipys_bits(grid, cell_m, data):
    """The kept parent codes decode to scipy's field bit for bit, per cell and whole, and
    the descent on them gives the reference cells."""
    grid = OccupancyGrid(grid.passable, cell_m=cell_m)
    goal = Cell(
        data.draw(st.integers(0, grid.height - 1)), data.draw(st.integers(0, grid.width - 1))
    )
    ref = scipy_field(grid, goal)
    cache = DistanceCache(grid)
    for r in range(grid.height):
        for c in range(grid.width):
            v = cache.value(goal, (r, c))
            assert v == ref[r, c] and type(v) is float
    assert np.array_equal(cache.field(goal), ref)
    assert np.array_equal(distance_field(grid, goal), ref)
    for start in free_cells(grid)[:10]:
        want = reference_descent(grid, ref, Cell(*start))
        got = cache.path(start, goal)
        assert (got is None) == (want is None)
        if want is not None:
            assert list(got.cells) == want
            assert got.length_m == Path.from_cells(grid, want).length_m


def test_cache_on_a_512_yard_matches_scipy():
    grid = yard(11, side=512, density=0.25)
    cache = DistanceCache(grid)
    rng = np.random.default_rng(4)
    cells = free_cells(grid)
    for i in rng.choice(len(cells), 3, replace=False):
        goal = Cell(*cells[i])
        ref = scipy_field(grid, goal)
        assert np.array_equal(cache.field(goal), ref)
        for j in rng.choice(len(cells), 5, replace=False):
            start = Cell(*cells[j])
            assert cache.value(goal, start) == ref[start]
            want = reference_descent(grid, ref, start)
            got = cache.path(start, goal)
            assert (got is None) == (want is None)
            if want is not None:
                assert list(got.cells) == want


@pytest.mark.skipif(not kernels.NUMBA, reason="the compiled search needs numba")
def test_fields_searched_into_one_reused_array_stay_scipys_bits():
    """On a map whose float64 field is 1 MiB or more the search writes into one reused array
    and the field is kept as codes and rows only: every field computed before stays exact."""
    from planning.fields import _KEEP_COMPUTED_BELOW

    grid = yard(12, side=400, density=0.25)
    assert grid.height * grid.width * 8 >= _KEEP_COMPUTED_BELOW
    cache = DistanceCache(grid)
    rng = np.random.default_rng(5)
    cells = free_cells(grid)
    goals = [Cell(*cells[i]) for i in rng.choice(len(cells), 3, replace=False)]
    starts = [Cell(*cells[j]) for j in rng.choice(len(cells), 40, replace=False)]
    for g in goals:  # computed one after another
        cache.value(g, starts[0])
    assert cache.computed == 3 and not cache._decoded
    cache._values.clear()  # read again through the kept codes and rows
    for g in goals:
        ref = scipy_field(grid, g)
        assert [cache.value(g, s) for s in starts] == [ref[s] for s in starts]
        assert cache.values(g, starts) == [ref[s] for s in starts]
        assert np.array_equal(cache.field(g), ref)


@pytest.mark.skipif(not kernels.NUMBA, reason="the compiled search needs numba")
def test_search_queues_that_run_out_of_room_are_grown_and_the_field_is_the_same():
    from planning.fields import field_and_codes, field_scratch

    grid = yard(5, side=60)
    goal = Cell(*free_cells(grid)[0])
    small = field_scratch(1)  # room for 16 cells: the search must ask for more
    out, codes = field_and_codes(grid, grid.flat_index(goal), small)
    assert small[0].size == 4 * grid.height * grid.width
    assert np.array_equal(out.reshape(grid.shape), scipy_field(grid, goal))
    again, codes_again = field_and_codes(grid, grid.flat_index(goal))
    assert np.array_equal(again, out) and np.array_equal(codes_again, codes)


def test_grid_route_simplification_is_the_rule_and_cells_are_a_lazy_route():
    from planning import CellRoute

    grid = yard(8, side=70, density=0.3)
    cache = DistanceCache(grid)
    cells = free_cells(grid)
    rng = np.random.default_rng(3)
    for _ in range(40):
        a, b = (Cell(*cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        path = cache.path(a, b)
        if path is None:
            continue
        assert isinstance(path.cells, CellRoute)
        want = Path.from_cells(grid, list(path.cells))
        assert path.cells == want.cells and tuple(path.cells) == want.cells
        assert path.cells[-1] == want.cells[-1] and path.cells[1:3] == want.cells[1:3]
        assert np.array_equal(path.waypoints, want.waypoints)
        assert path.length_m == want.length_m
        for tol in (1e-9, 1e-6):
            assert np.array_equal(path.simplified_waypoints(tol), reference_simplified(want, tol))
        for s in rng.uniform(-1.0, path.length_m + 1.0, 5).tolist():
            assert path.position_at(s) == want.position_at(s)
            assert type(path.position_at(s)[0]) is float


def test_a_chain_with_a_jump_or_a_repeat_is_simplified_by_the_general_rule():
    grid = OccupancyGrid(np.ones((6, 6), dtype=bool))
    for chain in ([0, 1, 1, 2, 8], [0, 2, 4, 10], [0, 7, 14, 15]):
        path = Path.from_flat_indices(grid, chain)
        ref = reference_simplified(Path.from_cells(grid, list(path.cells)))
        assert np.array_equal(path.simplified_waypoints(), ref)


def test_values_read_through_the_kept_rows_are_scipys_bits_everywhere():
    grid = OccupancyGrid(yard(12, side=70, density=0.3).passable, cell_m=0.3)
    cache = DistanceCache(grid)
    for goal in [Cell(*c) for c in free_cells(grid)[::900][:3]]:
        ref = scipy_field(grid, goal)
        got = np.array([[cache.value(goal, (r, c)) for c in range(70)] for r in range(70)])
        assert np.array_equal(got, ref)  # read from the decoded field (a small map)
        cache._decoded.clear()
        cache._values.clear()
        got = np.array([[cache.value(goal, (r, c)) for c in range(70)] for r in range(70)])
        assert np.array_equal(got, ref)  # read through the codes and the kept rows


@pytest.mark.parametrize("cell_m", [1.0, 0.3, 2.5])
def test_the_compiled_grid_polyline_gives_the_numpy_forms_bits(monkeypatch, cell_m):
    """from_flat_indices in one compiled pass (planning.kernels.grid_polyline) against its
    numpy form: the same waypoints, cumulative lengths, cells and simplified waypoints, bit
    for bit, on descents of a yard and on chains that are not grid routes."""
    from planning import kernels

    if kernels.grid_polyline is None:
        pytest.skip("numba is not installed")
    grid = OccupancyGrid(yard(5, side=60, density=0.3).passable, cell_m=cell_m)
    cache = DistanceCache(grid)
    cells = free_cells(grid)
    rng = np.random.default_rng(11)
    chains = [[0], [0, 1], [0, 1, 1, 2, 62], [0, 2, 4, 64], [5, 66, 127, 128, 129]]
    for _ in range(60):
        a, b = (Cell(*cells[i]) for i in rng.choice(len(cells), 2, replace=False))
        path = cache.path(a, b)
        if path is not None:
            chains.append([r * grid.width + c for r, c in path.cells])
    fast = [Path.from_flat_indices(grid, chain) for chain in chains]
    monkeypatch.setattr(kernels, "grid_polyline", None)
    slow = [Path.from_flat_indices(grid, chain) for chain in chains]
    for p, q in zip(fast, slow, strict=True):
        assert np.array_equal(p.waypoints, q.waypoints)
        assert np.array_equal(p.cumulative, q.cumulative)
        assert p.length_m == q.length_m and p.cells == q.cells
        for tol in (1e-9, 1e-3, 0.7):
            assert np.array_equal(p.simplified_waypoints(tol), q.simplified_waypoints(tol))
        assert not p.waypoints.flags.writeable and not p.cumulative.flags.writeable


def test_values_are_the_single_values_read_through_codes_or_decoded_fields():
    grid = OccupancyGrid(yard(13, side=70, density=0.3).passable, cell_m=0.3)
    cache = DistanceCache(grid)
    cells = [Cell(*c) for c in free_cells(grid)]
    rng = np.random.default_rng(5)
    goal = cells[17]
    asked = [cells[i] for i in rng.choice(len(cells), 40, replace=False)] + [goal, Cell(0, 0)]
    want = [cache.value(goal, c) for c in asked]
    assert cache.values(goal, asked) == want  # a small map: from the decoded field
    cache._decoded.clear()
    cache._values.clear()
    assert cache.values(goal, asked) == want  # through the codes, one compiled call
    assert cache.values(goal, asked[:1]) == want[:1] and cache.values(goal, []) == []
