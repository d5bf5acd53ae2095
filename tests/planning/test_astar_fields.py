import math

import numpy as np
import pytest

from planning import (
    Cell,
    DistanceCache,
    OccupancyGrid,
    astar,
    distance_field,
    kernels,
    path_from_field,
)

YARD = OccupancyGrid.from_strings(
    [
        "......",
        ".@@@@.",
        ".@..@.",
        ".@..@.",
        ".@@@@.",
        "......",
        "@@@@@@",
        "...@..",
    ],
    cell_m=0.5,
)


def test_astar_simple_and_metres():
    p = astar(YARD, Cell(0, 0), Cell(5, 5))
    assert p is not None and p.cells[0] == (0, 0) and p.cells[-1] == (5, 5)
    assert p.length_m == pytest.approx(0.5 * 10)
    assert p.start == YARD.cell_center_xy((0, 0))


def test_astar_same_cell_and_unreachable():
    p = astar(YARD, Cell(2, 2), Cell(2, 2))
    assert p is not None and p.length_m == 0.0 and len(p) == 1
    assert astar(YARD, Cell(0, 0), Cell(2, 2)) is None  # enclosed room
    assert astar(YARD, Cell(0, 0), Cell(7, 0)) is None
    assert astar(YARD, Cell(0, 0), Cell(1, 1)) is None  # blocked goal
    assert astar(YARD, Cell(1, 1), Cell(0, 0)) is None  # blocked start
    with pytest.raises(ValueError, match="outside"):
        astar(YARD, Cell(0, 0), Cell(8, 0))


def test_distance_field_values():
    f = distance_field(YARD, Cell(0, 0))
    assert f.shape == YARD.shape and f.dtype == np.float64
    assert f[0, 0] == 0 and f[5, 5] == pytest.approx(5.0)
    assert math.isinf(f[2, 2]) and math.isinf(f[1, 1]) and math.isinf(f[7, 0])
    assert np.isinf(distance_field(YARD, Cell(1, 1))).all()


def test_path_from_field_matches_astar():
    f = distance_field(YARD, Cell(5, 5))
    p = path_from_field(YARD, f, Cell(0, 0))
    assert p.length_m == pytest.approx(astar(YARD, Cell(0, 0), Cell(5, 5)).length_m)
    assert p.cells[-1] == (5, 5)
    assert path_from_field(YARD, f, Cell(2, 2)) is None


def test_distance_cache():
    c = DistanceCache(YARD)
    assert Cell(0, 0) not in c and c.nbytes == 0
    c.precompute([(0, 0), Cell(5, 5), (0, 0), (1, 1)])
    assert len(c) == 3 and (0, 0) in c and Cell(5, 5) in c
    cells = YARD.height * YARD.width
    if kernels.NUMBA:  # one byte of codes a cell, kept rows, and the free ones decoded beside
        from planning.fields import ROW_EVERY

        free = sum(bool(YARD.passable[c]) for c in [(0, 0), (5, 5), (1, 1)])
        rows = -(-YARD.height // ROW_EVERY) * YARD.width * 8
        assert c.nbytes == 3 * cells + free * (cells * 8 + rows)
    else:
        assert c.nbytes == 3 * cells * 8
    assert c.distance((0, 0), (5, 5)) == pytest.approx(5.0)
    assert c.distance((5, 5), (0, 0)) == pytest.approx(5.0)
    assert math.isinf(c.distance((0, 0), (2, 2)))
    assert not c.field((0, 0)).flags.writeable
    # distance() on two uncached cells computes the field of the second one.
    c.distance((0, 5), (7, 4))
    assert (7, 4) in c and (0, 5) not in c
    p = c.path((0, 5), (0, 0))
    assert p.cells[0] == (0, 5) and p.cells[-1] == (0, 0) and p.length_m == pytest.approx(2.5)
    assert c.path((0, 0), (2, 2)) is None
    assert "x" not in c
