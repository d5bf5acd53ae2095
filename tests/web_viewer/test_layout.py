"""The station's static geometry: merged cells, box meshes, world coordinates."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim.scenario import load_scenario
from desim.station import EQUIPMENT, build_station
from web_viewer.layout import BLOCK_STYLES, Block, box_mesh, build_layout, merge_cells


def _covered(rects, shape):
    grid = np.zeros(shape, dtype=int)
    for r0, c0, r1, c1 in rects:
        grid[r0 : r1 + 1, c0 : c1 + 1] += 1
    return grid


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.text(alphabet="ab", min_size=7, max_size=7),
        min_size=1,
        max_size=8,
    )
)
def test_merged_rectangles_cover_each_cell_of_the_kind_exactly_once(rows):
    rects = merge_cells(rows, "a")
    want = np.array([[ch == "a" for ch in row] for row in rows], dtype=int)
    assert (_covered(rects, want.shape) == want).all()


def test_the_shipped_yard_becomes_few_boxes():
    station = build_station(load_scenario("gas_station"))
    layout = build_layout(station)
    cells = sum(row.count(ch) for row in station.legend for ch in EQUIPMENT)
    boxes = sum(len(layout.blocks[ch]) for ch in EQUIPMENT if ch in layout.blocks)
    assert cells > 500 and boxes < cells / 20
    assert len(layout.points) == len(station.points) and len(layout.docks) == len(station.docks)
    assert set(layout.blocks) <= set(BLOCK_STYLES)
    assert {"#", "x", "="} <= set(layout.blocks)


def test_world_coordinates_put_north_up_and_invert():
    layout = build_layout(build_station(load_scenario("gas_station")))
    x, y, z = layout.to_world(10.5, 0.5, 2.0)  # a cell of the northern row
    assert (x, z) == (10.5, 2.0) and y == pytest.approx(layout.height_m - 0.5)
    assert layout.to_plant(x, y) == pytest.approx((10.5, 0.5))
    for (wx, wy), label in zip(layout.points, layout.point_labels, strict=True):
        assert 0 < wx < layout.width_m and 0 < wy < layout.height_m and label.startswith("p")


def test_box_mesh_has_outward_faces():
    vertices, faces = box_mesh([Block(0, 0, 2, 1, 0, 3), Block(5, 5, 6, 6, 0, 1)])
    assert vertices.shape == (16, 3) and faces.shape == (24, 3)
    centres = np.array([[1.0, 0.5, 1.5], [5.5, 5.5, 0.5]])
    for k, tri in enumerate(faces):
        a, b, c = vertices[tri].astype(float)
        normal = np.cross(b - a, c - a)
        outward = (a + b + c) / 3 - centres[k // 12]
        assert normal @ outward > 0
    empty_v, empty_f = box_mesh([])
    assert empty_v.shape == (0, 3) and empty_f.shape == (0, 3)
