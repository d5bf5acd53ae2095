"""Occupancy grids: the station map as an H x W array of passable cells.

Coordinates: a cell is ``Cell(row, col)``, 0-based from the top-left corner. Metric positions
are ``(x, y)`` in metres with ``x = (col + 0.5) * cell_m`` and ``y = (row + 0.5) * cell_m`` at
the cell centre, so x grows with the column and y with the row (MovingAI's x/y convention,
scaled by the cell size).

Motion model (MODEL.md section 3): 8-connected, a straight step costs ``cell_m``, a diagonal
step ``cell_m * sqrt(2)``, and a diagonal step is allowed only if both orthogonal cells it
passes between are passable (no corner cutting).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
import scipy.sparse

from .errors import MapFormatError

SQRT2 = math.sqrt(2.0)

# The fixed neighbour order: the four straight steps first (N, E, S, W), then the diagonals
# (NE, SE, SW, NW). Everything that breaks ties by "neighbour order" uses this tuple; bit k
# of a neighbour mask refers to MOVES[k].
MOVES: tuple[tuple[int, int], ...] = (
    (-1, 0), (0, 1), (1, 0), (0, -1),
    (-1, 1), (1, 1), (1, -1), (-1, -1),
)  # fmt: skip


class Cell(NamedTuple):
    """A grid cell, 0-based ``row`` (y) and ``col`` (x) from the top-left corner."""

    row: int
    col: int


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An H x W grid of passable (True) and blocked (False) cells of side ``cell_m`` metres.

    The dataclass uses ``eq=False``: two grids compare and hash by identity, which keeps the
    cached sparse graph and neighbour tables (computed on first use) tied to one object and
    lets a grid be a dict key. Compare contents with ``np.array_equal(a.passable,
    b.passable)``. ``passable`` is copied and made read-only on construction.
    """

    passable: np.ndarray
    cell_m: float = 1.0
    source: str = "<memory>"

    def __post_init__(self) -> None:
        arr = np.array(self.passable, dtype=bool, copy=True)
        if arr.ndim != 2:
            raise ValueError(f"passable must be a 2-D array, got shape {arr.shape}")
        if not (self.cell_m > 0 and math.isfinite(self.cell_m)):
            raise ValueError(f"cell_m must be a positive number of metres, got {self.cell_m!r}")
        arr.flags.writeable = False
        object.__setattr__(self, "passable", arr)
        object.__setattr__(self, "cell_m", float(self.cell_m))

    # -- shape -------------------------------------------------------------------------------
    @property
    def height(self) -> int:
        """Number of rows."""
        return int(self.passable.shape[0])

    @property
    def width(self) -> int:
        """Number of columns."""
        return int(self.passable.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)`` in cells."""
        return (self.height, self.width)

    # -- cells and coordinates ---------------------------------------------------------------
    def in_bounds(self, cell: tuple[int, int]) -> bool:
        """True if ``cell`` lies inside the grid."""
        r, c = cell
        return 0 <= r < self.passable.shape[0] and 0 <= c < self.passable.shape[1]

    def is_free(self, cell: tuple[int, int]) -> bool:
        """True if ``cell`` is inside the grid and passable."""
        return self.in_bounds(cell) and bool(self.passable[cell[0], cell[1]])

    def cell_center_xy(self, cell: tuple[int, int]) -> tuple[float, float]:
        """Metric centre ``(x, y)`` of ``cell`` in metres."""
        return ((cell[1] + 0.5) * self.cell_m, (cell[0] + 0.5) * self.cell_m)

    def cell_at_xy(self, x: float, y: float) -> Cell:
        """The cell containing the point ``(x, y)`` metres (may be out of bounds)."""
        return Cell(int(math.floor(y / self.cell_m)), int(math.floor(x / self.cell_m)))

    def flat_index(self, cell: tuple[int, int]) -> int:
        """Index ``row * width + col`` of ``cell`` in :meth:`csgraph` and flattened fields."""
        return int(cell[0]) * self.width + int(cell[1])

    def cell_of_index(self, index: int) -> Cell:
        """Inverse of :meth:`flat_index`."""
        r, c = divmod(int(index), self.width)
        return Cell(r, c)

    def neighbours(self, cell: tuple[int, int]) -> list[tuple[Cell, float]]:
        """Reachable neighbours of ``cell`` with step costs in metres, in ``MOVES`` order.

        A blocked or out-of-bounds cell has no neighbours.
        """
        if not self.is_free(cell):
            return []
        mask = int(self.neighbour_masks[cell[0], cell[1]])
        r, c = cell
        out = []
        for k, (dr, dc) in enumerate(MOVES):
            if mask >> k & 1:
                out.append((Cell(r + dr, c + dc), self.cell_m * (SQRT2 if k >= 4 else 1.0)))
        return out

    # -- derived tables (cached on the instance; the grid is immutable) ----------------------
    @cached_property
    def neighbour_masks(self) -> np.ndarray:
        """(H, W) uint8: bit k set where the step ``MOVES[k]`` from the cell is allowed."""
        h, w = self.shape
        free = self.passable
        padded = np.pad(free, 1, constant_values=False)
        masks = np.zeros((h, w), dtype=np.uint8)
        for k, (dr, dc) in enumerate(MOVES):
            ok = free & padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
            if dr and dc:  # no corner cutting: both straight cells must be free too
                ok &= padded[1 + dr : 1 + dr + h, 1 : 1 + w]
                ok &= padded[1 : 1 + h, 1 + dc : 1 + dc + w]
            masks |= ok.astype(np.uint8) << k
        masks.flags.writeable = False
        return masks

    @cached_property
    def neighbour_mask_list(self) -> list[int]:
        """:attr:`neighbour_masks` flattened to a list of ints (fast scalar reads)."""
        return self.neighbour_masks.ravel().tolist()

    @cached_property
    def _csgraph(self) -> scipy.sparse.csr_matrix:
        h, w = self.shape
        masks = self.neighbour_masks
        flat = np.arange(h * w, dtype=np.int64).reshape(h, w)
        rows, cols, costs = [], [], []
        for k, (dr, dc) in enumerate(MOVES):
            src = flat[(masks >> k & 1).astype(bool)]
            rows.append(src)
            cols.append(src + dr * w + dc)
            costs.append(np.full(src.size, self.cell_m * (SQRT2 if k >= 4 else 1.0)))
        n = h * w
        graph = scipy.sparse.csr_matrix(
            (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        )
        graph.sort_indices()
        return graph

    def csgraph(self) -> scipy.sparse.csr_matrix:
        """Sparse (H*W, H*W) matrix of step costs in metres over flat indices ``row*W+col``.

        Symmetric; blocked cells are isolated nodes. Built once per grid and cached; do not
        modify the returned matrix.
        """
        return self._csgraph

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_strings(
        cls,
        rows: Iterable[str],
        passable_chars: str = ".GS",
        cell_m: float = 1.0,
        source: str = "<memory>",
    ) -> OccupancyGrid:
        """Grid from text rows; characters in ``passable_chars`` are free, all others blocked.

        Raises :class:`MapFormatError` if the rows are empty or of unequal width.
        """
        rows = list(rows)
        if not rows or not rows[0]:
            raise MapFormatError(source, None, "expected at least one non-empty row")
        width = len(rows[0])
        for i, row in enumerate(rows):
            if len(row) != width:
                raise MapFormatError(
                    source, i + 1, f"row has {len(row)} characters, expected {width}"
                )
        codes = np.frombuffer("".join(rows).encode("utf-32-le"), dtype=np.uint32)
        allowed = np.array([ord(ch) for ch in passable_chars], dtype=np.uint32)
        free = np.isin(codes, allowed).reshape(len(rows), width)
        return cls(free, cell_m=cell_m, source=source)

    def to_strings(self, free: str = ".", blocked: str = "@") -> list[str]:
        """Rows of text, ``free`` for passable and ``blocked`` for blocked cells."""
        table = np.array([blocked, free])
        return ["".join(table[row.astype(np.intp)]) for row in self.passable]

    def __repr__(self) -> str:
        return (
            f"OccupancyGrid({self.height}x{self.width}, cell_m={self.cell_m}, "
            f"free={int(self.passable.sum())}, source={self.source!r})"
        )
