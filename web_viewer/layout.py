"""The station's static geometry for the 3D view: pure data, no viser (docs/ARCHITECTURE.md habit 13).

The scene is z-up with the plant's metres on the ground: world ``(X, Y) = (x, H - y)`` where
``(x, y)`` is the plant's position (``y`` grows southwards, row 0 is the north edge) and ``H``
the yard's north-south extent, so that the view from above reads like the layout file.

Cells of one kind are merged into few rectangles (runs along a row, extended down while the
next row has the same run), and each kind becomes one extruded mesh: a 80 x 60 yard is a
few dozen boxes instead of thousands of cubes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim.station import EQUIPMENT, StationMap

__all__ = [
    "BLOCK_STYLES",
    "Block",
    "BlockStyle",
    "StationLayout",
    "box_mesh",
    "build_layout",
    "merge_cells",
]


@dataclass(frozen=True, slots=True)
class BlockStyle:
    """How one kind of cell is drawn: extrusion height (m), colour, opacity (1 = opaque)."""

    label: str
    height_m: float
    color: tuple[int, int, int]
    opacity: float = 1.0


#: Legend character -> style. Equipment heights are rough real proportions (a compressor
#: house stands taller than a valve manifold); the no-go zone is a low translucent slab.
BLOCK_STYLES: dict[str, BlockStyle] = {
    "#": BlockStyle("fence", 1.8, (88, 96, 90)),
    "@": BlockStyle("wall", 1.5, (120, 118, 112)),
    "=": BlockStyle("road", 0.03, (92, 96, 104)),
    "G": BlockStyle("gate", 0.03, (160, 150, 90)),
    "x": BlockStyle("no-go zone", 0.25, (235, 70, 60), 0.45),
    "F": BlockStyle("filter", 2.6, (70, 120, 190)),
    "M": BlockStyle("meter", 1.8, (90, 160, 110)),
    "R": BlockStyle("regulator", 1.9, (150, 110, 195)),
    "C": BlockStyle("compressor", 5.0, (185, 95, 70)),
    "O": BlockStyle("odorizer", 2.2, (205, 180, 70)),
    "P": BlockStyle("pipe_rack", 3.0, (150, 150, 160)),
    "K": BlockStyle("control_room", 3.5, (232, 228, 214)),
    "V": BlockStyle("valve", 1.4, (215, 125, 55)),
    "H": BlockStyle("heater", 3.0, (160, 80, 120)),
    "T": BlockStyle("tank", 4.0, (205, 210, 218)),
}
assert {BLOCK_STYLES[c].label for c in EQUIPMENT} == set(EQUIPMENT.values())


@dataclass(frozen=True, slots=True)
class Block:
    """An axis-aligned box in world metres: ``[x0, x1] x [y0, y1] x [z0, z1]``."""

    x0: float
    y0: float
    x1: float
    y1: float
    z0: float
    z1: float


@dataclass(frozen=True)
class StationLayout:
    """Everything static the scene draws, in world metres (see the module docstring)."""

    width_m: float
    height_m: float
    cell_m: float
    blocks: dict[str, tuple[Block, ...]]  # legend character -> merged boxes
    docks: tuple[tuple[float, float], ...]  # world (X, Y) of each dock
    points: tuple[tuple[float, float], ...]  # world (X, Y) of each inspection point
    point_labels: tuple[str, ...]  # "p3 valve" for each inspection point

    def to_world(self, x: float, y: float, z: float = 0.0) -> tuple[float, float, float]:
        """World position of the plant position ``(x, y)`` metres at height ``z``."""
        return (x, self.height_m - y, z)

    def to_plant(self, wx: float, wy: float) -> tuple[float, float]:
        """Plant position of the world ground point ``(wx, wy)``."""
        return (wx, self.height_m - wy)


def merge_cells(rows: tuple[str, ...] | list[str], char: str) -> list[tuple[int, int, int, int]]:
    """Rectangles ``(row0, col0, row1, col1)`` (inclusive) covering every ``char`` cell once.

    A run of ``char`` along a row extends the rectangle above it when that rectangle spans
    exactly the same columns; otherwise it starts a new one."""
    done: list[tuple[int, int, int, int]] = []
    open_: dict[tuple[int, int], int] = {}  # (col0, col1) -> row0 of the open rectangle
    for r, row in enumerate(rows):
        runs: set[tuple[int, int]] = set()
        c, n = 0, len(row)
        while c < n:
            if row[c] != char:
                c += 1
                continue
            c0 = c
            while c < n and row[c] == char:
                c += 1
            runs.add((c0, c - 1))
        for span in sorted(set(open_) - runs):
            done.append((open_.pop(span), span[0], r - 1, span[1]))
        for span in sorted(runs - set(open_)):
            open_[span] = r
    for span in sorted(open_):
        done.append((open_[span], span[0], len(rows) - 1, span[1]))
    return sorted(done)


def build_layout(station: StationMap) -> StationLayout:
    """The static geometry of ``station`` (legend characters without a style are ground)."""
    grid = station.grid
    cm = grid.cell_m
    height = grid.height * cm
    blocks: dict[str, tuple[Block, ...]] = {}
    present = {ch for row in station.legend for ch in row}
    for char in sorted(present & set(BLOCK_STYLES)):
        style = BLOCK_STYLES[char]
        z0 = 0.01 if style.height_m < 0.1 else 0.0  # flat kinds float just above the ground
        blocks[char] = tuple(
            Block(
                c0 * cm, height - (r1 + 1) * cm, (c1 + 1) * cm, height - r0 * cm, z0, style.height_m
            )
            for r0, c0, r1, c1 in merge_cells(station.legend, char)
        )
    docks = tuple(_world_center(grid, cell, height) for cell in station.docks)
    points = tuple(_world_center(grid, p.cell, height) for p in station.points)
    labels = tuple(f"p{p.id} {p.equipment}" for p in station.points)
    return StationLayout(grid.width * cm, height, cm, blocks, docks, points, labels)


def _world_center(grid, cell, height: float) -> tuple[float, float]:
    x, y = grid.cell_center_xy(cell)
    return (x, height - y)


_BOX_FACES = np.array(
    [
        [0, 2, 1], [0, 3, 2],  # bottom (z0)
        [4, 5, 6], [4, 6, 7],  # top (z1)
        [0, 1, 5], [0, 5, 4],  # south (y0)
        [1, 2, 6], [1, 6, 5],  # east (x1)
        [2, 3, 7], [2, 7, 6],  # north (y1)
        [3, 0, 4], [3, 4, 7],  # west (x0)
    ],
    dtype=np.uint32,
)  # fmt: skip


def box_mesh(blocks: tuple[Block, ...] | list[Block]) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh of all ``blocks``: vertices (8 per box, float32) and faces
    (12 outward-facing triangles per box, uint32)."""
    if not blocks:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    b = np.array([(k.x0, k.y0, k.x1, k.y1, k.z0, k.z1) for k in blocks], dtype=np.float64)
    x0, y0, x1, y1, z0, z1 = b.T
    corners = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)]
    corners += [(x, y, z1) for x, y, _ in corners]
    vertices = np.stack([np.stack(c, axis=1) for c in corners], axis=1).reshape(-1, 3)
    faces = _BOX_FACES[None, :, :] + 8 * np.arange(len(blocks), dtype=np.uint32)[:, None, None]
    return vertices.astype(np.float32), faces.reshape(-1, 3)
