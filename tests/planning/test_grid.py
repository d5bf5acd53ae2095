import math

import numpy as np
import pytest

from planning import Cell, MapFormatError, OccupancyGrid, connected_components, largest_component

ROWS = [
    "..@.",
    ".@..",
    "....",
]


def test_shape_and_readonly():
    g = OccupancyGrid.from_strings(ROWS)
    assert (g.height, g.width, g.shape) == (3, 4, (3, 4))
    assert not g.passable.flags.writeable
    with pytest.raises(ValueError):
        g.passable[0, 0] = False


def test_constructor_copies_input():
    arr = np.ones((2, 2), dtype=bool)
    g = OccupancyGrid(arr)
    arr[0, 0] = False
    assert g.passable[0, 0]
    assert arr.flags.writeable


def test_cells_and_coordinates():
    g = OccupancyGrid.from_strings(ROWS, cell_m=0.5)
    assert g.in_bounds((2, 3)) and not g.in_bounds((3, 0)) and not g.in_bounds((0, -1))
    assert g.is_free((0, 0)) and not g.is_free((0, 2)) and not g.is_free((9, 9))
    assert g.cell_center_xy(Cell(1, 2)) == (1.25, 0.75)
    assert g.cell_at_xy(1.25, 0.75) == Cell(1, 2)
    assert g.cell_at_xy(0.49, 0.5) == Cell(1, 0)


def test_neighbours_order_costs_and_no_corner_cutting():
    g = OccupancyGrid.from_strings(ROWS)
    nb = g.neighbours(Cell(0, 0))
    # (1,1) is blocked, so is the diagonal to it; nothing diagonal from (0,0) is possible.
    assert nb == [(Cell(0, 1), 1.0), (Cell(1, 0), 1.0)]
    # (1,2) -> (0,3): orthogonals (0,2) blocked -> no diagonal; (2,1),(2,3) diagonals ok.
    nb = dict(g.neighbours(Cell(1, 2)))
    assert Cell(0, 3) not in nb
    assert nb[Cell(2, 3)] == pytest.approx(math.sqrt(2))
    assert Cell(2, 1) not in nb  # orthogonal (1,1) is blocked
    assert g.neighbours(Cell(0, 2)) == []


def test_csgraph_matches_neighbours_and_is_cached():
    g = OccupancyGrid.from_strings(ROWS, cell_m=2.0)
    m = g.csgraph()
    assert m is g.csgraph()
    assert (m != m.T).nnz == 0
    for r in range(g.height):
        for c in range(g.width):
            row = m.getrow(g.flat_index((r, c)))
            got = {g.cell_of_index(j): v for j, v in zip(row.indices, row.data, strict=True)}
            assert got == dict(g.neighbours(Cell(r, c)))


def test_grid_hashes_by_identity():
    a = OccupancyGrid.from_strings(ROWS)
    b = OccupancyGrid.from_strings(ROWS)
    assert a != b and a == a and len({a, b}) == 2


def test_from_strings_ragged_rows():
    with pytest.raises(MapFormatError) as e:
        OccupancyGrid.from_strings(["...", ".."], source="yard.txt")
    assert str(e.value) == "yard.txt:2: row has 2 characters, expected 3"


def test_bad_cell_size():
    with pytest.raises(ValueError):
        OccupancyGrid(np.ones((2, 2), bool), cell_m=0.0)


def test_connected_components_rule_and_labels():
    g = OccupancyGrid.from_strings(
        [
            ".@..",
            "@.@.",
            "....",
            "@@@@",
            "..@.",
        ]
    )
    count, labels = connected_components(g)
    # (0,0) touches (1,1) only diagonally with both orthogonals blocked: separate component.
    assert count == 4
    assert labels.dtype == np.int32
    assert labels[0, 0] == 0 and labels[0, 2] == 1 and labels[1, 1] == 1
    assert labels[4, 0] == 2 and labels[4, 3] == 3
    assert (labels[~g.passable] == -1).all()
    mask = largest_component(g)
    assert mask.sum() == 8 and mask[2, 0]


def test_largest_component_tie_takes_smallest_index():
    g = OccupancyGrid.from_strings(["..@..", "@@@@@", "..@.."])
    mask = largest_component(g)
    assert mask[0, 0] and mask[0, 1] and mask.sum() == 2
