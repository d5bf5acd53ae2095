"""Every .scen row of the MovingAI data is reproduced within 1e-6 (cells, cell_m = 1)."""

import pytest

from planning import DistanceCache, astar, check_rows, read_map, read_scen

SMALL = [
    ("empty-16-16.map", "empty-16-16-random-1.scen"),
    ("random-32-32-10.map", "random-32-32-10-random-1.scen"),
    ("room-32-32-4.map", "room-32-32-4-random-1.scen"),
    ("maze-32-32-2.map", "maze-32-32-2-random-1.scen"),
    ("maze-32-32-2.map", "maze-32-32-2-even-1.scen"),
    ("den312d.map", "den312d-random-1.scen"),
]
LARGE = [
    ("warehouse-10-20-10-2-1.map", "warehouse-10-20-10-2-1-random-1.scen"),
    ("den520d.map", "den520d-random-1.scen"),
    ("Berlin_1_256.map", "Berlin_1_256-random-1.scen"),
    ("Boston_2_256.map", "Boston_2_256.map.scen"),
    ("AR0011SR.map", "AR0011SR.map.scen"),
]
TOL = 1e-6


def _check_with_fields(data_dir, map_name, scen_name):
    grid = read_map(data_dir / map_name)
    rows = read_scen(data_dir / scen_name, grid)
    report = check_rows(grid, rows, method="field")
    bad = report.mismatches(TOL)
    assert not bad, f"{len(bad)} of {len(rows)} rows differ, first at line {bad[0].row.line}"
    assert len(report.checks) == len(rows)
    return grid, rows


@pytest.mark.parametrize(("map_name", "scen_name"), SMALL)
def test_small_maps_every_row_fields_and_astar(data_dir, map_name, scen_name):
    grid, rows = _check_with_fields(data_dir, map_name, scen_name)
    cache = DistanceCache(grid)
    for r in rows:
        assert abs(cache.path(r.start, r.goal).length_m - r.optimal_length) <= TOL
        for method in ("jps", "plain"):
            p = astar(grid, r.start, r.goal, method=method)
            assert p is not None
            assert abs(p.length_m - r.optimal_length) <= TOL, (method, r.line)
            assert p.cells[0] == r.start and p.cells[-1] == r.goal


@pytest.mark.slow
@pytest.mark.parametrize(("map_name", "scen_name"), LARGE)
def test_large_maps_every_row(data_dir, map_name, scen_name):
    grid, rows = _check_with_fields(data_dir, map_name, scen_name)
    # Every row by batched fields above; A* and field descent on a sample (A* on the
    # 512x512 map costs ~0.1 s per query in pure Python).
    cache = DistanceCache(grid)
    for r in rows[:: 10 if grid.width <= 256 else 40]:
        assert abs(astar(grid, r.start, r.goal, method="plain").length_m - r.optimal_length) <= TOL
        assert abs(cache.path(r.start, r.goal).length_m - r.optimal_length) <= TOL
        del cache._fields[r.goal]  # keep memory flat


@pytest.mark.parametrize(("map_name", "scen_name"), LARGE)
def test_large_maps_every_row_by_jump_point_astar(data_dir, map_name, scen_name):
    """All rows of the large maps by astar() (jump points: ~1 ms a query) in the default run."""
    grid = read_map(data_dir / map_name)
    rows = read_scen(data_dir / scen_name, grid)
    report = check_rows(grid, rows, method="astar")
    bad = report.mismatches(TOL)
    assert not bad, f"{len(bad)} of {len(rows)} rows differ, first at line {bad[0].row.line}"


def test_row_count_total(data_dir):
    total = sum(len(read_scen(data_dir / s)) for _, s in SMALL + LARGE)
    assert total == 8533
