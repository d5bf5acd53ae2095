"""Exact 8-connected A* on an :class:`~planning.grid.OccupancyGrid`.

The search runs over flat indices ``row * W + col`` with step costs in cells (1 and sqrt 2;
the result is scaled by ``cell_m``). Speed comes from tables built once per grid: each cell's
neighbour bitmask (bit k = step ``MOVES[k]`` allowed, corner cutting already excluded) and,
for each of the 256 masks, the tuple of ``(index offset, cost)`` steps, so the inner loop does
no bounds or passability checks. ``g`` is a list, ``closed`` a bytearray, the heap holds
``(f, -g, counter, index)``: ties in f go to the deeper node (fewer expansions on open
ground), then to the earlier push, which makes the result deterministic.

The octile heuristic ``max(dx, dy) + (sqrt2 - 1) * min(dx, dy)`` is consistent, so nodes are
closed once and the returned length is optimal.
"""

from __future__ import annotations

import math
from heapq import heappop, heappush

from .grid import MOVES, SQRT2, Cell, OccupancyGrid
from .paths import Path

_H_DIAG = SQRT2 - 2.0  # octile: dx + dy + (sqrt2 - 2) * min(dx, dy)


def _tables(grid: OccupancyGrid) -> tuple[list[int], list[tuple[tuple[int, float], ...]]]:
    """Per-cell neighbour masks and per-mask step tuples, cached on the grid object."""
    cached = grid.__dict__.get("_astar_tables")
    if cached is not None:
        return cached
    w = grid.width
    steps = [(dr * w + dc, SQRT2 if k >= 4 else 1.0) for k, (dr, dc) in enumerate(MOVES)]
    by_mask = [tuple(steps[k] for k in range(8) if m >> k & 1) for m in range(256)]
    tables = (grid.neighbour_masks.ravel().tolist(), by_mask)
    grid.__dict__["_astar_tables"] = tables  # frozen dataclass: bypass __setattr__ on purpose
    return tables


def _check_cell(grid: OccupancyGrid, cell: tuple[int, int], name: str) -> None:
    if not grid.in_bounds(cell):
        raise ValueError(f"{name} {tuple(cell)} is outside the {grid.height}x{grid.width} grid")


def astar_length(grid: OccupancyGrid, start: Cell, goal: Cell) -> float:
    """Shortest 8-connected distance in metres from ``start`` to ``goal`` (inf if none)."""
    found = _search(grid, start, goal)
    return math.inf if found is None else found[0] * grid.cell_m


def astar(grid: OccupancyGrid, start: Cell, goal: Cell) -> Path | None:
    """Shortest 8-connected path from ``start`` to ``goal`` (no corner cutting).

    Returns a :class:`Path` through cell centres whose ``length_m`` is the optimal length in
    metres, or ``None`` if the goal is unreachable or either endpoint is blocked. Raises
    ``ValueError`` for a cell outside the grid (a caller error, not an unreachable goal).
    """
    found = _search(grid, start, goal)
    if found is None:
        return None
    parent, s, g = found[1], found[2], found[3]
    w = grid.width
    chain = [g]
    while chain[-1] != s:
        chain.append(parent[chain[-1]])
    cells = [Cell(*divmod(i, w)) for i in reversed(chain)]
    return Path.from_cells(grid, cells)


def _search(grid: OccupancyGrid, start: Cell, goal: Cell):
    """A* core: ``(length in cells, parent list, start index, goal index)`` or None."""
    _check_cell(grid, start, "start")
    _check_cell(grid, goal, "goal")
    if not (grid.is_free(start) and grid.is_free(goal)):
        return None
    w = grid.width
    s = start[0] * w + start[1]
    t = goal[0] * w + goal[1]
    n = grid.height * w
    parent = [-1] * n
    if s == t:
        return 0.0, parent, s, t
    masks, by_mask = _tables(grid)
    return _run(masks, by_mask, n, w, s, t, parent)


def _run(masks, by_mask, n, w, s, t, parent):  # noqa: PLR0913 - hot loop, locals on purpose
    inf = math.inf
    hd = _H_DIAG
    tr, tc = divmod(t, w)
    g = [inf] * n
    closed = bytearray(n)
    push, pop = heappush, heappop
    sr, sc = divmod(s, w)
    dx, dy = abs(sc - tc), abs(sr - tr)
    g[s] = 0.0
    heap = [(dx + dy + hd * (dx if dx < dy else dy), 0.0, 0, s)]
    counter = 1
    while heap:
        _, neg_g, _, u = pop(heap)
        if closed[u]:
            continue
        if u == t:
            return -neg_g, parent, s, t
        closed[u] = 1
        gu = -neg_g
        for off, cost in by_mask[masks[u]]:
            v = u + off
            if closed[v]:
                continue
            ng = gu + cost
            if ng < g[v]:
                g[v] = ng
                parent[v] = u
                vr, vc = divmod(v, w)
                dx = vc - tc if vc > tc else tc - vc
                dy = vr - tr if vr > tr else tr - vr
                push(heap, (ng + dx + dy + hd * (dx if dx < dy else dy), -ng, counter, v))
                counter += 1
    return None
