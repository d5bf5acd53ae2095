"""Distance fields, cached per target, and connected components of a grid.

A distance field holds, for every cell, the exact 8-connected shortest distance in metres to
one source cell (``np.inf`` where unreachable or blocked): the values of one
``scipy.sparse.csgraph.dijkstra`` call over :meth:`OccupancyGrid.csgraph`, computed by the
compiled search of :mod:`planning.kernels` (the same bits) when numba is there, by scipy
otherwise. Since the graph is symmetric the field of a goal gives the distance from every
start to that goal, and steepest descent on it recovers an exact shortest path.
:class:`DistanceCache` computes fields on first use and keeps them compactly within a byte
budget.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Iterable, Sequence

import numpy as np
from scipy.sparse.csgraph import connected_components as _cc
from scipy.sparse.csgraph import dijkstra

from . import kernels
from .fieldstore import FieldStore, map_key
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
    if kernels.NUMBA:
        out, _ = field_and_codes(grid, i)
        return out.reshape(grid.shape)
    # directed=True: the matrix already holds both directions; it skips scipy's symmetrising.
    return dijkstra(grid.csgraph(), directed=True, indices=i).reshape(grid.shape)


def field_and_codes(
    grid: OccupancyGrid,
    source: int,
    scratch: list[np.ndarray] | None = None,
    out: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Flat float64 field and uint8 descent codes (:mod:`planning.kernels`) of flat free cell
    ``source``; needs numba. ``scratch``: the search's two queues (:func:`field_scratch`),
    reused between calls by a cache; grown in place when a search needs more room. ``out``:
    a flat float64 array of the grid's size to write the field into (and return), else a new
    one."""
    masks, offs, costs = _kernel_tables(grid)
    n = grid.height * grid.width
    if scratch is None:
        scratch = field_scratch(n)
    if out is None:
        out = np.empty(n)
    codes = np.empty(n, dtype=np.uint8)
    while not kernels.field_tree(masks, offs, costs, source, out, codes, *scratch):
        scratch[:] = field_scratch(4 * n)  # the bound: a cell enters a queue at most 4 times
    return out, codes


def field_scratch(size: int) -> list[np.ndarray]:
    """The two queues of :func:`planning.kernels.field_tree` with room for ``size`` cells each
    (a grid's cell count is enough for every map we know; the search asks for more if not)."""
    return [np.empty(max(size, 16), dtype=np.int32), np.empty(max(size, 16), dtype=np.int32)]


def _kernel_tables(grid: OccupancyGrid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Flat neighbour masks, the eight flat offsets and step costs (m) of :data:`MOVES`, the
    same floats as the weights of :meth:`OccupancyGrid.csgraph`; cached on the grid."""
    cached = grid.__dict__.get("_kernel_tables")
    if cached is None:
        w = grid.width
        offs = np.array([dr * w + dc for dr, dc in MOVES], dtype=np.int64)
        costs = np.array([grid.cell_m * (SQRT2 if k >= 4 else 1.0) for k in range(8)])
        cached = (np.ascontiguousarray(grid.neighbour_masks.ravel()), offs, costs)
        grid.__dict__["_kernel_tables"] = cached  # frozen dataclass: cache beside the fields
    return cached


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
    if kernels.NUMBA:
        masks_a, offs, costs = _kernel_tables(grid)
        flat = field.ravel()
        out = np.empty(min(masks_a.size, 4096), dtype=np.int64)
        n = kernels.descend_into(masks_a, offs, costs, flat, start, out)
        if n < 0 and out.size < masks_a.size:  # a long path: room for every cell
            out = np.empty(masks_a.size, dtype=np.int64)
            n = kernels.descend_into(masks_a, offs, costs, flat, start, out)
        if n < 0:
            raise ValueError("field is not a distance field of this grid (descent did not reach 0)")
        return out[:n].tolist()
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
ROW_EVERY = 16  # beside a field's codes, the distances of every 16th row (value reads)
_DROW = np.array([dr for dr, _ in MOVES], dtype=np.int64)  # rows each move goes down
_DECODED = 4  # whole float64 fields kept beside the descent codes for field() callers
# ... or as many as fit in this many bytes, if more (all of them on a small map, where a value
# read from a decoded field costs an array index instead of a call into compiled code)
_DECODED_BYTES = 16 * 1024 * 1024
_VALUES = 1 << 17  # single values remembered by DistanceCache.value (about 16 MiB)
# A computed field is kept decoded as well (a value read is then an array index) where its
# float64 array is smaller than this: there the decoded fields kept are many (on a small map
# all of them). On a larger map, where they are a few of a thousand, the search writes into
# one reused array instead: a fresh array of 2 MiB a field (yard512) costs more in page
# faults than the reads of the few kept ones gain.
_KEEP_COMPUTED_BELOW = 1 << 20


class DistanceCache:
    """Distance fields of one grid, computed on first use and kept within a byte budget.

    The values are exactly those of :func:`distance_field` (scipy's dijkstra, bit for bit),
    so a run never depends on when a field was computed or dropped. With numba (the normal
    case) a field is kept as its descent codes, one byte a cell (:mod:`planning.kernels`), and
    the distances of every ``ROW_EVERY``-th row (half a byte a cell more), where a value read
    stops walking its chain of codes:
    :meth:`value` and :meth:`path` decode what they read, :meth:`field` decodes a whole
    float64 array (the last few are kept). Without numba fields are kept as float64 arrays.
    When the kept fields exceed ``budget_bytes`` the least recently used go (the newest
    always stays) and are computed again when next asked for. ``hits``, ``misses`` and
    ``evictions`` count look-ups of fields; of the misses, ``computed`` were computed and
    ``loaded`` read from ``store``.

    ``store`` (a :class:`planning.fieldstore.FieldStore` of this grid, numba only): a field
    missing in memory is read from it if there, else computed and written to it. A stored
    field is the same codes and rows as a computed one (the file is checked, and refused and
    recomputed if it does not match), so results never depend on the store.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        budget_bytes: int = DEFAULT_BUDGET_BYTES,
        store: FieldStore | None = None,
    ) -> None:
        if budget_bytes <= 0:
            raise ValueError(f"budget_bytes must be positive, got {budget_bytes!r}")
        if store is not None and store.key != map_key(grid, ROW_EVERY):
            raise ValueError("store: a FieldStore of another grid or row spacing")
        self.grid = grid
        self.budget_bytes = int(budget_bytes)
        self.store = store if kernels.NUMBA else None
        self.computed = 0
        self.loaded = 0
        self._fields: OrderedDict[Cell, np.ndarray] = OrderedDict()  # codes or float64
        self._rows: dict[Cell, np.ndarray] = {}  # kept rows of the distances beside the codes
        self._decoded: OrderedDict[Cell, np.ndarray] = OrderedDict()
        self._nbytes = 0
        self.hits = 0
        self.misses = 0
        self.evictions = 0
        self._values: dict[tuple[int, int, int, int], float] = {}
        self._trees = kernels.NUMBA
        self._scratch: tuple[list[np.ndarray], np.ndarray] | None = None
        self._value_tables: tuple[np.ndarray, np.ndarray, int, np.ndarray] | None = None
        self._field_out: np.ndarray | None = None  # the search's output on larger maps

    # -- storage -------------------------------------------------------------------------------
    def _work(self) -> tuple[list[np.ndarray], np.ndarray]:
        """Scratch arrays of the kernels: the search's (:func:`field_scratch`) and one of a
        cell and more (a chain of codes, a descent)."""
        if self._scratch is None:
            n = self.grid.height * self.grid.width
            self._scratch = (field_scratch(n), np.empty(n + 1, dtype=np.int64))
        return self._scratch

    def _entry(self, key: Cell) -> np.ndarray:
        """The kept form of the field of ``key`` (computed now if missing), marked as used."""
        fields = self._fields
        found = fields.get(key)
        if found is not None:
            self.hits += 1
            fields.move_to_end(key)
            return found
        self.misses += 1
        _source_index(self.grid, key)
        if not self._trees:
            self.computed += 1
            return self._store(key, distance_field(self.grid, key))
        n = self.grid.height * self.grid.width
        if not self.grid.passable[key]:
            none = np.full(n, kernels.NONE, dtype=np.uint8)
            return self._store(key, none, np.zeros((0, self.grid.width)))
        store = self.store
        if store is not None:
            stored = store.load(key)
            if stored is not None:
                self.loaded += 1
                return self._store(key, *stored)
        scratch = self._work()[0]
        source = self.grid.flat_index(key)
        if n * 8 < _KEEP_COMPUTED_BELOW:
            flat, codes = field_and_codes(self.grid, source, scratch)
            field = self._keep_decoded(key, flat)
        else:
            if self._field_out is None:
                self._field_out = np.empty(n)
            flat, codes = field_and_codes(self.grid, source, scratch, self._field_out)
            field = flat.reshape(self.grid.shape)
        self.computed += 1
        rows = field[::ROW_EVERY].copy()
        if store is not None:
            store.save(key, codes, rows)
        return self._store(key, codes, rows)

    def _store(self, cell: Cell, kept: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        kept.flags.writeable = False
        self._fields[cell] = kept
        self._nbytes += kept.nbytes
        if rows is not None:
            rows.flags.writeable = False
            self._rows[cell] = rows
            self._nbytes += rows.nbytes
        self._shrink()
        return kept

    def _keep_decoded(self, cell: Cell, field: np.ndarray) -> np.ndarray:
        field = field.reshape(self.grid.shape)
        field.flags.writeable = False
        self._decoded[cell] = field
        self._nbytes += field.nbytes
        while len(self._decoded) > max(_DECODED, _DECODED_BYTES // max(field.nbytes, 1)):
            self._nbytes -= self._decoded.popitem(last=False)[1].nbytes
        return field

    def _shrink(self) -> None:
        while self._nbytes > self.budget_bytes and self._decoded:
            self._nbytes -= self._decoded.popitem(last=False)[1].nbytes
        while self._nbytes > self.budget_bytes and len(self._fields) > 1:
            cell, old = self._fields.popitem(last=False)
            self._nbytes -= old.nbytes
            rows = self._rows.pop(cell, None)
            if rows is not None:
                self._nbytes -= rows.nbytes
            self.evictions += 1

    def precompute(self, cells: Iterable[tuple[int, int]]) -> None:
        """Compute the fields of all ``cells`` not yet cached (without numba, in one batched
        dijkstra call). Within the budget: beyond it the least recently used fields go."""
        todo: list[Cell] = []
        for c in cells:
            cell = Cell(int(c[0]), int(c[1]))
            _source_index(self.grid, cell)
            if cell not in self._fields and cell not in todo:
                todo.append(cell)
        if self._trees:
            for c in todo:
                self._entry(c)
                self.misses -= 1  # asked for ahead, not looked up
            return
        free = [c for c in todo if self.grid.passable[c]]
        for c in todo:
            if not self.grid.passable[c]:
                self._store(c, np.full(self.grid.shape, np.inf))
        if not free:
            return
        idx = [self.grid.flat_index(c) for c in free]
        rows = dijkstra(self.grid.csgraph(), directed=True, indices=idx)
        self.computed += len(free)
        for c, row in zip(free, rows, strict=True):
            self._store(c, row.reshape(self.grid.shape).copy())  # a copy frees the batch

    # -- queries -------------------------------------------------------------------------------
    def field(self, cell: tuple[int, int]) -> np.ndarray:
        """Read-only (H, W) float64 distance field (metres) to ``cell``."""
        key = Cell(int(cell[0]), int(cell[1]))
        kept = self._entry(key)
        if not self._trees:
            return kept
        found = self._decoded.get(key)
        if found is not None:
            self._decoded.move_to_end(key)
            return found
        _, offs, costs = _kernel_tables(self.grid)
        out = np.empty(kept.size)
        kernels.decode_into(kept, offs, costs, out, self._work()[1])
        field = self._keep_decoded(key, out)
        self._shrink()
        return field

    def value(self, goal: tuple[int, int], cell: tuple[int, int]) -> float:
        """``field(goal)[cell]`` as a Python float (metres), without decoding the field.

        The values read are remembered (up to ``_VALUES`` of them, then forgotten at once):
        a plant asks for the same few robot places and goals again and again."""
        key = (goal[0], goal[1], cell[0], cell[1])
        found = self._values.get(key)
        if found is None:
            found = self._value(goal, cell)
            if len(self._values) >= _VALUES:
                self._values.clear()
            self._values[key] = found
        return found

    def _value(self, goal: tuple[int, int], cell: tuple[int, int]) -> float:
        key = goal if type(goal) is Cell else Cell(int(goal[0]), int(goal[1]))
        kept = self._fields.get(key)
        if kept is None:
            kept = self._entry(key)
        else:  # _entry's hit, inline: a plant reads values of kept fields all the time
            self.hits += 1
            self._fields.move_to_end(key)
        if not self._trees:
            return float(kept[cell[0], cell[1]])
        decoded = self._decoded.get(key)
        if decoded is not None:  # the same bits as decoding the codes (planning.kernels)
            return float(decoded[cell[0], cell[1]])
        offs, costs, w, stack = self._value_kernel_tables()
        flat = int(cell[0]) * w + int(cell[1])
        rows = self._rows[key]
        return kernels.value_from_rows(kept, offs, costs, _DROW, rows, ROW_EVERY, w, flat, stack)

    def _value_kernel_tables(self) -> tuple[np.ndarray, np.ndarray, int, np.ndarray]:
        """(offsets, step costs, width, scratch stack) of the value kernels, made once."""
        tables = self._value_tables
        if tables is None:
            _, offs, costs = _kernel_tables(self.grid)
            tables = self._value_tables = (offs, costs, self.grid.width, self._work()[1])
        return tables

    def values(self, goal: tuple[int, int], cells: Sequence[tuple[int, int]]) -> list[float]:
        """``[value(goal, c) for c in cells]``, the same floats. Where the field of ``goal``
        is kept as codes only, in one call into compiled code for all the cells (a plant asks
        for the distances of every idle robot to a task at once), bypassing the single-value
        memo."""
        key = goal if type(goal) is Cell else Cell(int(goal[0]), int(goal[1]))
        if not self._trees or key in self._decoded or len(cells) < 2:
            return [self.value(key, c) for c in cells]  # remembered, or an array index
        kept = self._entry(key)  # one look-up of the field for all the cells
        offs, costs, w, stack = self._value_kernel_tables()
        flats = np.array([int(c[0]) * w + int(c[1]) for c in cells], dtype=np.int64)
        out = np.empty(flats.size)
        kernels.values_from_rows(
            kept, offs, costs, _DROW, self._rows[key], ROW_EVERY, w, flats, stack, out
        )
        return out.tolist()

    def distance(self, a: tuple[int, int], b: tuple[int, int]) -> float:
        """Shortest distance in metres from cell ``a`` to cell ``b`` (inf if unreachable): the
        field of ``b`` read at ``a`` (always that field, so the value never depends on what
        happens to be cached)."""
        return self.value(b, a)

    def path(self, a: tuple[int, int], b: tuple[int, int]) -> Path | None:
        """Exact shortest path from ``a`` to ``b`` by descent on the field of ``b`` (the cells
        and bits of :func:`path_from_field`). Not cached: a descent costs microseconds."""
        start = a if type(a) is Cell else Cell(int(a[0]), int(a[1]))
        if not self._trees:
            return path_from_field(self.grid, self.field(b), start)
        u = _source_index(self.grid, start)
        key = b if type(b) is Cell else Cell(int(b[0]), int(b[1]))
        kept = self._entry(key)
        if kept[u] == kernels.NONE:
            return None
        offs = _kernel_tables(self.grid)[1]
        chain = self._work()[1]
        # follow_codes and Path.from_flat_indices of the chain, in one compiled call
        grid = self.grid
        return Path._from_polyline(
            *kernels.follow_polyline(kept, offs, u, chain, grid.width, float(grid.cell_m))
        )

    @property
    def nbytes(self) -> int:
        """Bytes held by the kept fields (at most ``budget_bytes`` beyond one field)."""
        return self._nbytes

    def cells(self) -> list[Cell]:
        """Cells whose field is kept, least recently used first."""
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
