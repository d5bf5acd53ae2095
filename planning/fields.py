"""Distance fields, cached per target, and connected components of a grid.

A distance field holds, for every cell, the exact 8-connected shortest distance in metres to
one source cell (``np.inf`` where unreachable or blocked). It is one
``scipy.sparse.csgraph.dijkstra`` call over :meth:`OccupancyGrid.csgraph`; since the graph is
symmetric the field of a goal gives the distance from every start to that goal, and steepest
descent on it recovers an exact shortest path.
"""

from __future__ import annotations

import math
from collections import OrderedDict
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


def _descent_steps(grid: OccupancyGrid) -> tuple[tuple[tuple[int, float], ...], ...]:
    """For each of the 256 neighbour masks, the allowed steps ``(flat offset, cost m)`` in
    :data:`MOVES` order; cached on the grid (it depends on its width and cell size only)."""
    cached = grid.__dict__.get("_descent_steps")
    if cached is None:
        w, cell_m = grid.width, grid.cell_m
        steps = [
            (dr * w + dc, cell_m * (SQRT2 if k >= 4 else 1.0)) for k, (dr, dc) in enumerate(MOVES)
        ]
        cached = tuple(tuple(steps[k] for k in range(8) if m >> k & 1) for m in range(256))
        grid.__dict__["_descent_steps"] = cached  # frozen dataclass: cache beside the fields
    return cached


def descend(grid: OccupancyGrid, field: np.ndarray, start: int) -> list[int] | None:
    """Flat indices of the steepest-descent chain from flat ``start`` to the field's source.

    From each cell it steps to the neighbour n minimising ``step_cost + field[n]`` (the first
    such neighbour in :data:`MOVES` order) until ``field == 0``; ``None`` if ``field[start]``
    is inf. Each step reads only the allowed neighbours (a table per neighbour mask).
    """
    value = field.ravel().item  # a Python float per read: cheaper than tolist() of the field
    if math.isinf(value(start)):
        return None
    masks = grid.neighbour_mask_list
    table = _descent_steps(grid)
    u = start
    chain = [u]
    append = chain.append
    inf = math.inf
    for _ in range(len(masks)):  # a shortest path visits each cell at most once
        if value(u) == 0.0:
            return chain
        best, best_v = inf, -1
        for off, cost in table[masks[u]]:
            d = cost + value(u + off)
            if d < best:
                best, best_v = d, u + off
        u = best_v
        append(u)
    raise ValueError("field is not a distance field of this grid (descent did not reach 0)")


def path_from_field(grid: OccupancyGrid, field: np.ndarray, start: Cell) -> Path | None:
    """Exact shortest path from ``start`` to the source of ``field`` by steepest descent.

    From each cell it steps to the neighbour n minimising ``step_cost + field[n]`` (ties by
    neighbour order, :data:`planning.grid.MOVES`) until ``field == 0``. Returns ``None`` if
    ``field[start]`` is inf. ``field`` must come from :func:`distance_field` on this grid.
    """
    _source_index(grid, start)
    chain = descend(grid, field, start[0] * grid.width + start[1])
    if chain is None:
        return None
    return Path.from_flat_indices(grid, chain)


DEFAULT_BUDGET_BYTES = 512 * 1024 * 1024


class DistanceCache:
    """Distance fields of one grid, computed on first use and kept within a byte budget.

    Each field is one (H, W) float64 array (``8 * H * W`` bytes), exactly what
    :func:`distance_field` returns: the values are those of scipy's dijkstra, bit for bit, so
    that runs do not depend on when a field was computed. When the cached fields exceed
    ``budget_bytes``, the least recently used ones are dropped (the newest is always kept);
    a dropped field is computed again when next asked for, with the same values. Fields are
    read-only. ``hits``, ``misses`` and ``evictions`` count :meth:`field` look-ups.
    """

    def __init__(self, grid: OccupancyGrid, budget_bytes: int = DEFAULT_BUDGET_BYTES) -> None:
        if budget_bytes <= 0:
            raise ValueError(f"budget_bytes must be positive, got {budget_bytes!r}")
        self.grid = grid
        self.budget_bytes = int(budget_bytes)
        self._fields: OrderedDict[Cell, np.ndarray] = OrderedDict()
        self._nbytes = 0
        self.hits = 0
        self.misses = 0
        self.evictions = 0

    def precompute(self, cells: Iterable[tuple[int, int]]) -> None:
        """Compute the fields of all ``cells`` not yet cached, in one batched dijkstra call.

        Within the budget: fields beyond it push out the least recently used ones (and, if
        ``cells`` alone exceed it, the first of their own)."""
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
            self._store(c, row.reshape(self.grid.shape).copy())  # a copy frees the batch

    def _store(self, cell: Cell, field: np.ndarray) -> np.ndarray:
        field.flags.writeable = False
        self._fields[cell] = field
        self._nbytes += field.nbytes
        while self._nbytes > self.budget_bytes and len(self._fields) > 1:
            _, old = self._fields.popitem(last=False)
            self._nbytes -= old.nbytes
            self.evictions += 1
        return field

    def field(self, cell: tuple[int, int]) -> np.ndarray:
        """Read-only distance field (metres) to ``cell``, computed on first use and cached."""
        key = Cell(int(cell[0]), int(cell[1]))
        fields = self._fields
        found = fields.get(key)
        if found is None:
            self.misses += 1
            return self._store(key, distance_field(self.grid, key))
        self.hits += 1
        fields.move_to_end(key)
        return found

    def distance(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Shortest distance in metres from cell ``a`` to cell ``b`` (inf if unreachable): the
        field of ``b`` read at ``a`` (always that field, so the value never depends on what
        happens to be cached)."""
        return float(self.field(b)[a[0], a[1]])

    def path(self, a: tuple[int, int], b: tuple[int, int]) -> Path | None:
        """Exact shortest path from ``a`` to ``b`` by descent on the field of ``b``.

        Not cached: a cache of paths grew with the horizon (about 8 KB a path) while a
        descent costs tens of microseconds."""
        return path_from_field(self.grid, self.field(b), Cell(int(a[0]), int(a[1])))

    @property
    def nbytes(self) -> int:
        """Bytes held by the cached fields (at most ``budget_bytes`` beyond one field)."""
        return self._nbytes

    def cells(self) -> list[Cell]:
        """Cells whose field is cached, least recently used first."""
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
