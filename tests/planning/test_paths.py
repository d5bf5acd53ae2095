import math

import numpy as np
import pytest

from planning import Cell, OccupancyGrid, Path


def _l_path():
    return Path.from_waypoints([[0, 0], [3, 0], [3, 4]])


def test_lengths_and_cumulative():
    p = _l_path()
    assert p.length_m == 7.0
    assert p.cumulative.tolist() == [0.0, 3.0, 7.0]
    assert p.start == (0.0, 0.0) and p.end == (3.0, 4.0)
    assert not p.waypoints.flags.writeable and not p.cumulative.flags.writeable


def test_position_at_clamps_and_interpolates():
    p = _l_path()
    assert p.position_at(-1) == (0.0, 0.0)
    assert p.position_at(1.5) == (1.5, 0.0)
    assert p.position_at(3.0) == (3.0, 0.0)
    assert p.position_at(5.0) == (3.0, 2.0)
    assert p.position_at(99) == (3.0, 4.0)
    np.testing.assert_allclose(
        p.positions_at([-1, 1.5, 5.0, 99]), [[0, 0], [1.5, 0], [3, 2], [3, 4]]
    )


def test_segment_index():
    p = _l_path()
    assert [p.segment_index_at(s) for s in (-1, 0, 2.9, 3, 6, 7, 8)] == [0, 0, 0, 1, 1, 1, 1]
    assert Path.from_waypoints([[1, 1]]).segment_index_at(3) == 0


def test_zero_length_segments_are_harmless():
    p = Path.from_waypoints([[0, 0], [1, 0], [1, 0], [2, 0]])
    assert p.position_at(1.0) == (1.0, 0.0)
    assert p.position_at(1.5) == (1.5, 0.0)
    assert p.simplified().waypoints.tolist() == [[0, 0], [2, 0]]


def test_remaining_from():
    p = _l_path()
    r = p.remaining_from(5.0)
    assert r.start == (3.0, 2.0) and r.end == p.end and r.length_m == pytest.approx(2.0)
    assert p.remaining_from(3.0).waypoints.tolist() == [[3, 0], [3, 4]]
    end = p.remaining_from(10)
    assert len(end) == 1 and end.length_m == 0 and end.start == p.end
    assert p.remaining_from(-2).length_m == 7.0


def test_prepend_and_simplified():
    p = _l_path().prepend((-1.0, 0.0))
    assert p.length_m == 8.0 and p.start == (-1.0, 0.0)
    assert p.prepend(p.start) is p
    s = p.simplified()
    assert s.waypoints.tolist() == [[-1, 0], [3, 0], [3, 4]] and s.length_m == p.length_m


def test_simplified_keeps_reversal():
    p = Path.from_waypoints([[0, 0], [2, 0], [1, 0]])
    assert len(p.simplified()) == 3 and p.simplified().length_m == 3.0


def test_from_cells_uses_centres_and_metres():
    g = OccupancyGrid.from_strings(["...", "..."], cell_m=2.0)
    p = Path.from_cells(g, [Cell(0, 0), Cell(1, 1), Cell(1, 2)])
    assert p.waypoints.tolist() == [[1, 1], [3, 3], [5, 3]]
    assert p.length_m == pytest.approx(2 * math.sqrt(2) + 2)
    assert p.cells == (Cell(0, 0), Cell(1, 1), Cell(1, 2))


def test_invalid():
    with pytest.raises(ValueError):
        Path.from_waypoints(np.zeros((0, 2)))
    with pytest.raises(ValueError):
        Path.from_waypoints([[0, np.nan]])
