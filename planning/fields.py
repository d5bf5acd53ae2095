"""Distance fields, cached per target, and connected components of a grid.

A distance field holds, for every cell, the exact 8-connected shortest distance in metres to
one source cell (``np.inf`` where unreachable or blocked). It is one
``scipy.sparse.csgraph.dijkstra`` call over :meth:`OccupancyGrid.csgraph`; since the graph is
symmetric the field of a goal gives the distance from every start to that goal, and steepest
descent on it recovers an exact shortest path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy.sparse.csgraph import connected_components as _cc
from scipy.sparse.csgraph import dijkstra

from .grid import MOVES, SQRT2, Cell, OccupancyGrid
from .paths import Path


def _source_index(grid: OccupancyGrid, cell: tuple[int, int]) -> int:
    if not grid.in_bounds(cell):
        raise ValueError(f"cell {tuple(cell)} is outside the {grid.height}x{grid.width} grid")
    return grid.flat_index(cell)


def distance_field(grid: OccupancyGrid, source: Cell) -> np.ndarray:
    """(H, W) float64 shortest distances in metres from ``source`` to every cell.

    ``np.inf`` where unreachable or blocked; all ``inf`` if ``source`` itself is blocked.
    """
    i = _source_index(grid, source)
    if not grid.passable[source[0], source[1]]:
        return np.full(grid.shape, np.inf)
    # directed=True: the matrix already holds both directions; it skips scipy's symmetrising.
    return dijkstra(grid.csgraph(), directed=True, indices=i).reshape(grid.shape)


def path_from_field(grid: OccupancyGrid, field: np.ndarray, start: Cell) -> Path | None:
    """Exact shortest path from ``start`` to the source of ``field`` by steepest descent.

    From each cell it steps to the neighbour n minimising ``step_cost + field[n]`` (ties by
    neighbour order, :data:`planning.grid.MOVES`) until ``field == 0``. Returns ``None`` if
    ``field[start]`` is inf. ``field`` must come from :func:`distance_field` on this grid.
    """
    _source_index(grid, start)
    # read cells one at a time (ndarray.item gives a Python float): converting the whole field
    # to a list cost more than the descent itself on every call
    value = field.ravel().item
    w = grid.width
    u = start[0] * w + start[1]
    if math.isinf(value(u)):
        return None
    masks = grid.neighbour_mask_list
    cell_m = grid.cell_m
    steps = [(dr * w + dc, cell_m * (SQRT2 if k >= 4 else 1.0)) for k, (dr, dc) in enumerate(MOVES)]
    chain = [u]
    for _ in range(len(masks)):  # a shortest path visits each cell at most once
        if value(u) == 0.0:
            return Path.from_cells(grid, [Cell(*divmod(i, w)) for i in chain])
        best, best_v, m = math.inf, -1, masks[u]
        for k in range(8):
            if m >> k & 1:
                off, cost = steps[k]
                d = cost + value(u + off)
                if d < best:
                    best, best_v = d, u + off
        u = best_v
        chain.append(u)
    raise ValueError("field is not a distance field of this grid (descent did not reach 0)")


class DistanceCache:
    """Distance fields of one grid, computed on demand and kept, one per target cell.

    Memory: one (H, W) float64 array per cached cell (``nbytes``); 54 fields of a 257x256
    map take about 28 MB. Fields are read-only.
    """

    def __init__(self, grid: OccupancyGrid) -> None:
        self.grid = grid
        self._fields: dict[Cell, np.ndarray] = {}

    def precompute(self, cells: Iterable[tuple[int, int]]) -> None:
        """Compute the fields of all ``cells`` not yet cached, in one batched dijkstra call."""
        todo: list[Cell] = []
        for c in cells:
            cell = Cell(int(c[0]), int(c[1]))
            _source_index(self.grid, cell)
            if cell not in self._fields and cell not in todo:
                todo.append(cell)
        free = [c for c in todo if self.grid.passable[c]]
        for c in todo:
            if not self.grid.passable[c]:
                self._store(c, np.full(self.grid.shape, np.inf))
        if not free:
            return
        idx = [self.grid.flat_index(c) for c in free]
        rows = dijkstra(self.grid.csgraph(), directed=True, indices=idx)
        for c, row in zip(free, rows, strict=True):
            self._store(c, row.reshape(self.grid.shape))

    def _store(self, cell: Cell, field: np.ndarray) -> np.ndarray:
        field.flags.writeable = False
        self._fields[cell] = field
        return field

    def field(self, cell: tuple[int, int]) -> np.ndarray:
        """Read-only distance field (metres) to ``cell``, computed and cached on first use."""
        key = Cell(int(cell[0]), int(cell[1]))
        found = self._fields.get(key)
        if found is None:
            found = self._store(key, distance_field(self.grid, key))
        return found

    def distance(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Shortest distance in metres between cells ``a`` and ``b`` (inf if unreachable).

        Uses the field of ``b`` if cached, else that of ``a``, else computes the field of b.
        """
        fb = self._fields.get(Cell(int(b[0]), int(b[1])))
        if fb is not None:
            return float(fb[a[0], a[1]])
        fa = self._fields.get(Cell(int(a[0]), int(a[1])))
        if fa is not None:
            return float(fa[b[0], b[1]])
        return float(self.field(b)[a[0], a[1]])

    def path(self, a: tuple[int, int], b: tuple[int, int]) -> Path | None:
        """Exact shortest path from ``a`` to ``b`` by descent on the field of ``b``.

        Not cached: a cache of paths grew with the horizon (about 8 KB a path) while a
        descent costs tens of microseconds."""
        return path_from_field(self.grid, self.field(b), Cell(int(a[0]), int(a[1])))

    @property
    def nbytes(self) -> int:
        """Bytes held by the cached fields."""
        return sum(f.nbytes for f in self._fields.values())

    def cells(self) -> list[Cell]:
        """Cells whose field is cached, in insertion order."""
        return list(self._fields)

    def __contains__(self, cell: object) -> bool:
        try:
            return Cell(int(cell[0]), int(cell[1])) in self._fields  # type: ignore[index]
        except (TypeError, IndexError, ValueError):
            return False

    def __len__(self) -> int:
        return len(self._fields)


def connected_components(grid: OccupancyGrid) -> tuple[int, np.ndarray]:
    """Components of the free cells under the 8-connected, no-corner-cutting moves.

    Returns ``(count, labels)`` with ``labels`` an (H, W) int32 array: -1 on blocked cells,
    else 0..count-1 numbered in order of each component's smallest flat index.
    """
    _, raw = _cc(grid.csgraph(), directed=False)
    labels = np.full(grid.height * grid.width, -1, dtype=np.int32)
    free = grid.passable.ravel()
    if not free.any():
        return 0, labels.reshape(grid.shape)
    uniq, first, inverse = np.unique(raw[free], return_index=True, return_inverse=True)
    rank = np.empty(uniq.size, dtype=np.int32)
    rank[np.argsort(first, kind="stable")] = np.arange(uniq.size, dtype=np.int32)
    labels[free] = rank[inverse]
    return int(uniq.size), labels.reshape(grid.shape)


def largest_component(grid: OccupancyGrid) -> np.ndarray:
    """(H, W) bool mask of the largest component (ties: the one with the smallest index)."""
    count, labels = connected_components(grid)
    if count == 0:
        return np.zeros(grid.shape, dtype=bool)
    sizes = np.bincount(labels[labels >= 0], minlength=count)
    return labels == int(np.argmax(sizes))
