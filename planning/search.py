"""Exact 8-connected shortest paths on an :class:`~planning.grid.OccupancyGrid` by A*.

Two engines, both octile-heuristic A* with no corner cutting, both exact (they reproduce the
MovingAI optimal lengths) and deterministic:

- ``method="jps"`` (default): A* over jump points with precomputed jump distances (JPS+, see
  :mod:`planning.jps`). It pushes only jump points through the heap, which made it 17-24x
  faster than ``networkx.astar_path`` on the 256x256 benchmark maps (benchmarks/README.md).
- ``method="plain"``: classic A* over every cell. Flat indices, per-cell neighbour tuples
  (split into straight and diagonal steps so the cost is a constant per loop), list ``g``,
  bytearray ``closed``, locals bound for the hot loop, heap keys ``(f, g, counter, index)``
  (ties in f go to the smaller g, which expanded the fewest nodes on the benchmark maps).
  A successor whose f does not exceed the f of the node being expanded is already minimal,
  so it goes on a LIFO stack and skips the heap. Only 2.5-4x faster than networkx (the heap
  traffic dominates; see benchmarks/README.md), so it is not the default; kept as
  the reference engine and for comparison in ``benchmarks/planning.py``.

The octile heuristic ``max(dx, dy) + (sqrt2 - 1) * min(dx, dy)`` is consistent, so nodes
close once and the returned length is optimal. Searches run in cells (steps 1 and sqrt 2);
the returned :class:`Path` is in metres.
"""

from __future__ import annotations

import math
from heapq import heappop, heappush

import numpy as np

from .grid import MOVES, SQRT2, Cell, OccupancyGrid
from .jps import expand_jump_points, jps_search
from .paths import Path

_HD = SQRT2 - 2.0  # octile: dx + dy + (sqrt2 - 2) * min(dx, dy)
METHODS = ("jps", "plain")


def astar(grid: OccupancyGrid, start: Cell, goal: Cell, *, method: str = "jps") -> Path | None:
    """Shortest 8-connected path from ``start`` to ``goal`` (no corner cutting).

    Returns a :class:`Path` through cell centres whose ``length_m`` is the optimal length
    in metres (``cell_m`` times the grid length), or ``None`` if the goal is unreachable
    or either endpoint is blocked. Raises ``ValueError`` for a cell outside the grid (a
    caller error, not an unreachable goal) or an unknown ``method``.
    """
    found = _search(grid, start, goal, method)
    if found is None:
        return None
    return Path.from_cells(grid, [Cell(r, c) for r, c in found[1]])


def astar_length(grid: OccupancyGrid, start: Cell, goal: Cell, *, method: str = "jps") -> float:
    """Shortest 8-connected distance in metres from ``start`` to ``goal`` (inf if none)."""
    found = _search(grid, start, goal, method)
    return math.inf if found is None else found[0] * grid.cell_m


def _search(grid: OccupancyGrid, start, goal, method: str):
    """``(length in cells, [(row, col), ...])`` or None."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    for name, cell in (("start", start), ("goal", goal)):
        if not grid.in_bounds(cell):
            raise ValueError(f"{name} {tuple(cell)} is outside the {grid.height}x{grid.width} grid")
    if not (grid.is_free(start) and grid.is_free(goal)):
        return None
    w = grid.width
    s = int(start[0]) * w + int(start[1])
    t = int(goal[0]) * w + int(goal[1])
    if method == "jps":
        found = jps_search(grid, s, t)
        return None if found is None else (found[0], expand_jump_points(found[1], w))
    found = _plain(grid, s, t)
    if found is None:
        return None
    length, parent = found
    chain = [t]
    while chain[-1] != s:
        chain.append(parent[chain[-1]])
    return length, [divmod(i, w) for i in reversed(chain)]


def _plain_tables(grid: OccupancyGrid):
    """Per-cell straight/diagonal neighbour tuples and row/col lists, cached on the grid."""
    cached = grid.__dict__.get("_plain_tables")
    if cached is not None:
        return cached
    w = grid.width
    n = grid.height * w
    masks = grid.neighbour_masks.ravel().tolist()
    index = list(range(n))  # share int objects between the tuples
    offsets = [dr * w + dc for dr, dc in MOVES]
    straight: list[tuple[int, ...]] = [()] * n
    diagonal: list[tuple[int, ...]] = [()] * n
    for u in np.flatnonzero(grid.passable.ravel()).tolist():
        m = masks[u]
        straight[u] = tuple(index[u + offsets[k]] for k in range(4) if m >> k & 1)
        diagonal[u] = tuple(index[u + offsets[k]] for k in range(4, 8) if m >> k & 1)
    rows = [i // w for i in range(n)]
    cols = [i % w for i in range(n)]
    cached = (straight, diagonal, rows, cols)
    grid.__dict__["_plain_tables"] = cached  # frozen dataclass: cache beside the fields
    return cached


def _plain(grid: OccupancyGrid, s: int, t: int):  # noqa: C901 - one hot loop, kept whole
    """Plain A*: ``(length in cells, parent list)`` or None."""
    straight, diagonal, rows, cols = _plain_tables(grid)
    n = len(rows)
    inf, sq2, hd = math.inf, SQRT2, _HD
    tr, tc = rows[t], cols[t]
    g = [inf] * n
    parent = [-1] * n
    closed = bytearray(n)
    push, pop = heappush, heappop
    heap: list = []
    stack = [(0.0, s)]  # (g, node) of successors that skip the heap
    spop, sadd = stack.pop, stack.append
    g[s] = 0.0
    dx, dy = abs(cols[s] - tc), abs(rows[s] - tr)
    fu = dx + dy + hd * (dx if dx < dy else dy)
    counter = 0
    while True:
        if stack:
            gu, u = spop()
            if closed[u] or gu != g[u]:
                continue
        elif heap:
            fu, gu, _, u = pop(heap)
            if closed[u]:
                continue
        else:
            return None
        if u == t:
            return gu, parent
        closed[u] = 1
        for nbrs, ng in ((straight[u], gu + 1.0), (diagonal[u], gu + sq2)):
            for v in nbrs:
                if ng < g[v]:
                    g[v] = ng
                    parent[v] = u
                    dx = cols[v] - tc
                    if dx < 0:
                        dx = -dx
                    dy = rows[v] - tr
                    if dy < 0:
                        dy = -dy
                    f = ng + dx + dy + hd * (dx if dx < dy else dy)
                    if f <= fu:
                        sadd((ng, v))
                    else:
                        push(heap, (f, ng, counter, v))
                        counter += 1
