"""JPS+ : jump point search with precomputed jump distances, no corner cutting.

Exact octile A* whose successors are pruned by the canonical ordering of equal-cost grid
paths (Harabor & Grastien, AAAI 2011), with the jump scans replaced by tables computed once
per grid (S. Rabin, "JPS+: Over 100x Faster than A*", Game AI Pro 2, 2015, whose model is
ours: 8-connected, a diagonal step only if both straight cells beside it are free). Plain
A* in pure Python spends its time pushing cells through the heap; JPS+ pushes only jump
points and reads each move's reach from a list, which is what makes it fast here.

Tables, one per move k of :data:`planning.grid.MOVES`, int per cell (flat ``r * W + c``):

- straight k: a *jump point* for travel along k is a free cell, entered from a free cell,
  with a forced neighbour: a perpendicular cell free while the cell behind it is blocked.
  ``dist > 0``: the next jump point along k is ``dist`` steps away; ``dist <= 0``: no jump
  point, ``-dist`` steps are possible before a wall.
- diagonal k: the same, where a cell is a jump point if a straight scan along either
  component of k from it has a jump point (``dist > 0`` in that table).

Search: from a node entered along move k, try k, its two straight components (diagonal k)
or the two perpendiculars and the two forward diagonals (straight k); from the start, all
eight. A move whose ray meets the goal (straight), or reaches the goal's row or column
inside the goal's quadrant (diagonal), targets that cell instead of the next jump point.
Verified against every row of the MovingAI data and against a networkx model of the rules.
"""

from __future__ import annotations

import math
from heapq import heappop, heappush

import numpy as np

from .grid import MOVES, SQRT2, OccupancyGrid

_HD = SQRT2 - 2.0
# Moves tried after entering a node along move k (indices into MOVES).
_PRUNED = (
    (0, 4, 7, 1, 3),  # N: N, NE, NW, E, W
    (1, 4, 5, 0, 2),  # E: E, NE, SE, N, S
    (2, 5, 6, 1, 3),  # S: S, SE, SW, E, W
    (3, 6, 7, 0, 2),  # W: W, SW, NW, N, S
    (4, 0, 1),  # NE: NE, N, E
    (5, 2, 1),  # SE: SE, S, E
    (6, 2, 3),  # SW: SW, S, W
    (7, 0, 3),  # NW: NW, N, W
    tuple(range(8)),  # start
)


def _shift(a: np.ndarray, dr: int, dc: int) -> np.ndarray:
    """``out[r, c] = a[r + dr, c + dc]``, False outside the grid."""
    h, w = a.shape
    p = np.pad(a, 1, constant_values=False)
    return p[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]


def _straight_table(free: np.ndarray, dr: int, dc: int) -> np.ndarray:
    behind = _shift(free, -dr, -dc)
    pr, pc = abs(dc), abs(dr)  # a perpendicular
    forced = (_shift(free, pr, pc) & ~_shift(behind, pr, pc)) | (
        _shift(free, -pr, -pc) & ~_shift(behind, -pr, -pc)
    )
    jump = free & behind & forced
    return _sweep(free, jump, dr, dc)


def _sweep(free: np.ndarray, jump: np.ndarray, dr: int, dc: int, step_ok=None) -> np.ndarray:
    """Fill ``dist`` line by line against the direction of travel (vectorised per line)."""
    h, w = free.shape
    dist = np.zeros((h, w), dtype=np.int64)
    if dr:  # rows are processed one at a time, each from the row ahead of it
        order = range(h - 1, -1, -1) if dr > 0 else range(h)
        for r in order:
            rn = r + dr
            if not 0 <= rn < h:
                continue
            lo, hi = max(0, -dc), w - max(0, dc)
            nxt = slice(lo + dc, hi + dc)
            d_next = dist[rn, nxt]
            val = np.where(d_next > 0, d_next + 1, d_next - 1)
            val = np.where(jump[rn, nxt], 1, val)
            can = free[rn, nxt] if step_ok is None else step_ok[r, lo:hi]
            dist[r, lo:hi] = np.where(can, val, 0)
    else:
        order = range(w - 1, -1, -1) if dc > 0 else range(w)
        for c in order:
            cn = c + dc
            if not 0 <= cn < w:
                continue
            d_next = dist[:, cn]
            val = np.where(d_next > 0, d_next + 1, d_next - 1)
            val = np.where(jump[:, cn], 1, val)
            dist[:, c] = np.where(free[:, cn], val, 0)
    return dist


def _diagonal_table(free, dr, dc, vert: np.ndarray, horiz: np.ndarray) -> np.ndarray:
    nxt_free = _shift(free, dr, dc)
    step_ok = _shift(free, dr, 0) & _shift(free, 0, dc) & nxt_free & free
    # step_ok[r, c]: the diagonal step out of (r, c) is allowed; a cell is a diagonal jump
    # point if a straight component from it has a jump point.
    jump = (vert > 0) | (horiz > 0)
    return _sweep(free, jump, dr, dc, step_ok=step_ok)


def jump_tables(grid: OccupancyGrid) -> list[list[int]]:
    """Eight jump-distance lists (see the module docstring), cached on the grid object."""
    cached = grid.__dict__.get("_jps_tables")
    if cached is None:
        free = grid.passable
        straight = {k: _straight_table(free, *MOVES[k]) for k in range(4)}
        tables = [straight[k] for k in range(4)]
        comps = {4: (0, 1), 5: (2, 1), 6: (2, 3), 7: (0, 3)}
        for k in range(4, 8):
            v, hz = comps[k]
            tables.append(_diagonal_table(free, *MOVES[k], straight[v], straight[hz]))
        cached = [t.ravel().tolist() for t in tables]
        grid.__dict__["_jps_tables"] = cached  # frozen dataclass: cache beside the fields
    return cached


def jps_search(grid: OccupancyGrid, s: int, t: int) -> tuple[float, list[int]] | None:
    """Length in cells and the jump points (flat indices) from ``s`` to ``t``, or None.

    Heap keys are ``(f, g, counter, node)``: ties in f go to the smaller g, then to the
    earlier push, so the result is deterministic.
    """
    if s == t:
        return 0.0, [s]
    tables = jump_tables(grid)
    w = grid.width
    tr, tc = divmod(t, w)
    offsets = [dr * w + dc for dr, dc in MOVES]
    pruned = _PRUNED
    hd = _HD
    sq2 = SQRT2
    inf = math.inf
    g = {s: 0.0}
    parent = {s: -1}
    entered = {s: 8}
    closed = set()
    heap = [(0.0, 0.0, 0, s)]
    counter = 1
    push, pop = heappush, heappop
    while heap:
        _, gu, _, u = pop(heap)
        if u in closed:
            continue
        if u == t:
            return gu, _chain(parent, t)
        closed.add(u)
        ur, uc = divmod(u, w)
        gr, gc = tr - ur, tc - uc  # goal offset from u
        for k in pruned[entered[u]]:
            d = tables[k][u]
            reach = d if d > 0 else -d
            dr, dc = MOVES[k]
            if k < 4:  # straight: does the ray meet the goal first?
                along = gr * dr + gc * dc
                if (gc if dr else gr) == 0 and 0 < along <= reach:
                    v, steps = t, along
                elif d > 0:
                    v, steps = u + d * offsets[k], d
                else:
                    continue
                ng = gu + steps
            else:  # diagonal: stop where the goal's row or column is met, in its quadrant
                ar, ac = gr * dr, gc * dc
                if ar > 0 and ac > 0 and (ar <= reach or ac <= reach):
                    steps = ar if ar < ac else ac
                    v = u + steps * offsets[k]
                elif d > 0:
                    v, steps = u + d * offsets[k], d
                else:
                    continue
                ng = gu + steps * sq2
            if ng < g.get(v, inf):
                g[v] = ng
                parent[v] = u
                entered[v] = k
                vr, vc = divmod(v, w)
                dx = vc - tc if vc > tc else tc - vc
                dy = vr - tr if vr > tr else tr - vr
                push(heap, (ng + dx + dy + hd * (dx if dx < dy else dy), ng, counter, v))
                counter += 1
    return None


def _chain(parent: dict[int, int], t: int) -> list[int]:
    out = [t]
    while parent[out[-1]] >= 0:
        out.append(parent[out[-1]])
    out.reverse()
    return out


def expand_jump_points(points: list[int], w: int) -> list[tuple[int, int]]:
    """Cells ``(row, col)`` of every step between consecutive jump points (flat indices)."""
    cells: list[tuple[int, int]] = []
    for a, b in zip(points, points[1:], strict=False):
        ar, ac = divmod(a, w)
        br, bc = divmod(b, w)
        sr = (br > ar) - (br < ar)
        sc = (bc > ac) - (bc < ac)
        steps = max(abs(br - ar), abs(bc - ac))
        cells.extend((ar + k * sr, ac + k * sc) for k in range(steps))
    cells.append(divmod(points[-1], w))
    return cells
