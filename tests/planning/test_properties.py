"""Property tests on random small grids (deterministic: derandomized hypothesis)."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from planning import (
    Cell,
    ClearanceChecker,
    Path,
    astar,
    connected_components,
    distance_field,
    parse_map,
    path_from_field,
    smooth_path,
    write_map,
)

from .strategies import free_cells, grids, reference_graph

SETTINGS = settings(
    derandomize=True,
    max_examples=100,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)


def _pair(data, grid):
    cells = free_cells(grid)
    assume(cells)
    a = data.draw(st.sampled_from(cells))
    b = data.draw(st.sampled_from(cells))
    return Cell(*a), Cell(*b)


def _assert_valid_route(grid, path, a, b):
    cells = path.cells
    assert cells[0] == a and cells[-1] == b
    steps = 0.0
    for u, v in zip(cells, cells[1:], strict=False):
        assert grid.is_free(u) and grid.is_free(v)
        dr, dc = v.row - u.row, v.col - u.col
        assert max(abs(dr), abs(dc)) == 1
        if dr and dc:  # no corner cutting
            assert grid.is_free((u.row + dr, u.col)) and grid.is_free((u.row, u.col + dc))
        steps += grid.cell_m * (math.sqrt(2) if dr and dc else 1.0)
    assert path.length_m == pytest.approx(steps, abs=1e-9)


@pytest.mark.parametrize("method", ["jps", "plain"])
@SETTINGS
@given(grid=grids(), data=st.data())
def test_astar_equals_field_and_reference(method, grid, data):
    a, b = _pair(data, grid)
    field = distance_field(grid, b)
    ref = reference_graph(grid)
    try:
        expected = nx.dijkstra_path_length(ref, a, b)
    except nx.NetworkXNoPath:
        expected = math.inf
    assert field[a] == pytest.approx(expected, abs=1e-9) or field[a] == expected
    p = astar(grid, a, b, method=method)
    if math.isinf(expected):
        assert p is None
        assert path_from_field(grid, field, a) is None
        return
    assert p.length_m == pytest.approx(expected, abs=1e-9)
    _assert_valid_route(grid, p, a, b)
    q = path_from_field(grid, field, a)
    assert q.length_m == pytest.approx(expected, abs=1e-9)
    _assert_valid_route(grid, q, a, b)


@SETTINGS
@given(grid=grids(), data=st.data())
def test_symmetry(grid, data):
    a, b = _pair(data, grid)
    dab = distance_field(grid, b)[a]
    dba = distance_field(grid, a)[b]
    assert dab == pytest.approx(dba, abs=1e-9) or (math.isinf(dab) and math.isinf(dba))
    for method in ("jps", "plain"):
        pa, pb = astar(grid, a, b, method=method), astar(grid, b, a, method=method)
        assert (pa is None) == (pb is None)
        if pa is not None:
            assert pa.length_m == pytest.approx(pb.length_m, abs=1e-9)


@SETTINGS
@given(grid=grids(max_side=8), data=st.data())
def test_unreachable_across_a_wall_is_none(grid, data):
    # Put a full blocked column through the grid: nothing crosses it.
    h, w = grid.shape
    assume(w >= 3)
    col = data.draw(st.integers(1, w - 2))
    free = grid.passable.copy()
    free[:, col] = False
    walled = type(grid)(free, cell_m=grid.cell_m)
    left = [c for c in free_cells(walled) if c[1] < col]
    right = [c for c in free_cells(walled) if c[1] > col]
    assume(left and right)
    a, b = Cell(*data.draw(st.sampled_from(left))), Cell(*data.draw(st.sampled_from(right)))
    assert astar(walled, a, b) is None
    assert astar(walled, a, b, method="plain") is None
    assert math.isinf(distance_field(walled, b)[a])


@SETTINGS
@given(grid=grids())
def test_components_match_reference(grid):
    count, labels = connected_components(grid)
    ref = reference_graph(grid)
    comps = list(nx.connected_components(ref))
    assert count == len(comps)
    for comp in comps:
        assert len({int(labels[c]) for c in comp}) == 1
    assert (labels[~grid.passable] == -1).all()
    # numbered by smallest flat index
    firsts = [min(r * grid.width + c for r, c in comp) for comp in comps]
    order = [int(labels.flat[i]) for i in sorted(firsts)]
    assert order == list(range(count))


@SETTINGS
@given(grid=grids())
def test_map_roundtrip(grid, tmp_path_factory):
    f = tmp_path_factory.mktemp("rt") / "g.map"
    write_map(grid, f)
    back = parse_map(f.read_text())
    assert np.array_equal(back.passable, grid.passable)


polylines = st.lists(
    st.tuples(st.integers(-20, 20), st.integers(-20, 20)), min_size=1, max_size=8
).map(lambda pts: Path.from_waypoints(np.array(pts, dtype=float) / 2))


@SETTINGS
@given(path=polylines, s=st.floats(-5, 80), t=st.floats(0, 80))
def test_position_and_remaining_consistency(path, s, t):
    clamped = min(max(s, 0.0), path.length_m)
    rest = path.remaining_from(s)
    assert rest.start == pytest.approx(path.position_at(s), abs=1e-9)
    assert rest.end == path.end
    assert rest.length_m == pytest.approx(path.length_m - clamped, abs=1e-9)
    assert rest.position_at(t) == pytest.approx(path.position_at(clamped + t), abs=1e-9)
    x, y = path.position_at(s)
    assert np.allclose(path.positions_at([s])[0], (x, y), atol=1e-12)
    i = path.segment_index_at(s)
    assert 0 <= i <= max(len(path) - 2, 0)
    if len(path) >= 2:
        assert path.cumulative[i] <= clamped + 1e-12 <= path.cumulative[i + 1] + 1e-12
    simple = path.simplified()
    assert simple.length_m == pytest.approx(path.length_m, abs=1e-9)
    assert simple.position_at(s) == pytest.approx(path.position_at(s), abs=1e-9)
    pre = path.prepend((0.0, 0.0))
    assert pre.start == (0.0, 0.0)
    assert pre.position_at(pre.length_m - path.length_m + clamped) == pytest.approx(
        path.position_at(s), abs=1e-9
    )


@SETTINGS
@given(
    grid=grids(max_side=7, cell_m=1.0),
    p=st.tuples(st.floats(0, 7), st.floats(0, 7)),
    q=st.tuples(st.floats(0, 7), st.floats(0, 7)),
    margin=st.sampled_from([0.0, 0.2, 0.45]),
)
def test_exact_segment_check_agrees_with_dense_sampling(grid, p, q, margin):
    check = ClearanceChecker(grid, margin)
    samples = np.linspace(0.0, 1.0, 801)
    ok_samples = all(
        check.point_ok(p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])) for t in samples
    )
    if check.segment_ok(p, q):
        assert ok_samples


@SETTINGS
@given(grid=grids(), data=st.data(), margin=st.sampled_from([0.1, 0.2, 0.3]))
def test_smooth_path_is_clear_and_not_longer(grid, data, margin):
    a, b = _pair(data, grid)
    p = astar(grid, a, b)
    assume(p is not None)
    check = ClearanceChecker(grid, margin * grid.cell_m)
    assert check.path_ok(p.waypoints)  # grid paths keep half a cell of clearance
    s = smooth_path(grid, p, margin * grid.cell_m)
    assert s.start == p.start and s.end == p.end
    assert s.length_m <= p.length_m + 1e-9
    assert check.path_ok(s.waypoints)
