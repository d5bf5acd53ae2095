"""Compiled grid kernels (numba): exact distance fields, kept as descent codes, and descents.

``field_tree`` computes the same float64 field as ``scipy.sparse.csgraph.dijkstra`` on
:meth:`OccupancyGrid.csgraph`, bit for bit, several times faster, and beside it one byte a
cell: the *descent code* of the cell, the first move in :data:`planning.grid.MOVES` order
from the cell to a neighbour ``u`` with ``field[u] + cost == field[cell]`` exactly. Those codes
are all a cache needs to keep: a cell's distance is the sum of its chain's steps added from
the source outwards, which is the very float the search computed (``value_at``,
``decode_into``), so a field costs an eighth of its float64 size and nothing is lost; and the
chain of codes from a cell *is* the steepest descent of :func:`planning.fields.descend` (which
steps to the first neighbour minimising ``cost + field[n]``; that minimum is ``field[cell]``
itself, see below), so a path costs one step a cell (``follow_codes``).

Why scipy's bits agree: for positive weights, the distances any label-setting search produces
are the unique solution of ``d[v] = min over neighbours u of fl(d[u] + w(u, v))`` with
``d[source] = 0`` (by induction over the nodes in increasing ``d``: each value is the minimum
over neighbours of smaller value, all known by then, and ``fl(x + w)`` is monotone in x),
whatever the order of equal keys. The search here is Dijkstra's with two FIFO queues, one for
straight and one for diagonal steps: the grid has only those two step costs, and nodes are
settled in increasing distance, so the keys pushed on each queue never decrease and the
smaller of the two heads is the next node to settle (no heap, no buckets). A node pushed again
after an improvement is skipped when its stale entry comes up. Every neighbour ``u`` with
``d[u] + w == d[v]`` has the smaller distance, so it is settled, and relaxes ``v``, before
``v`` is: when ``v`` is settled, the first of its settled neighbours in ``MOVES`` order that
gives its distance exactly is its descent code.

``descend_into`` is :func:`planning.fields.descend` compiled on a float64 field.

The kernels run only when numba imports; :mod:`planning.fields` falls back to scipy and to
the Python descent otherwise (same results, slower). ``NUMBA`` says which is in use.
"""

from __future__ import annotations

import math

import numpy as np

try:  # numba is a dependency; the fallback keeps a broken install usable
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None  # type: ignore[assignment]

NUMBA = _numba is not None


CODES_VERSION = 1  # what a code means; bump on any change (stored fields are keyed by it)
SOURCE = 8  # code of the source cell
NONE = 255  # code of a cell with no path (blocked or cut off)


def _field_tree(masks, offs, costs, source, out, codes, straight, diagonal):  # pragma: no cover
    """Distances into ``out`` (float64) and descent codes into ``codes`` (uint8) from flat free
    cell ``source``; ``straight`` and ``diagonal`` are int32 scratch, the queues of moves 0-3
    and 4-7 (:data:`MOVES`). Returns False if a queue ran out of room (then nothing is
    valid; each cell enters each queue at most four times, so ``4 * n`` always suffices).

    A cell is settled when it gets its code (not ``NONE``); its code is found then, among its
    settled neighbours, before it relaxes the others."""
    out[:] = np.inf
    codes[:] = NONE
    out[source] = 0.0
    cap_a = straight.size
    cap_b = diagonal.size
    ha = ta = hb = tb = 0
    u = source
    code = SOURCE
    while True:
        du = out[u]
        m = masks[u]
        for k in range(4):
            if (m >> k) & 1:
                v = u + offs[k]
                if codes[v] != NONE:
                    if code == NONE and out[v] + costs[k] == du:
                        code = k
                    continue
                dv = du + costs[k]
                if dv < out[v]:
                    out[v] = dv
                    if ta == cap_a:
                        return False
                    straight[ta] = v
                    ta += 1
        for k in range(4, 8):
            if (m >> k) & 1:
                v = u + offs[k]
                if codes[v] != NONE:
                    if code == NONE and out[v] + costs[k] == du:
                        code = k
                    continue
                dv = du + costs[k]
                if dv < out[v]:
                    out[v] = dv
                    if tb == cap_b:
                        return False
                    diagonal[tb] = v
                    tb += 1
        codes[u] = code
        # the next cell to settle: the queue head of smaller distance, settled entries skipped
        while ha < ta and codes[straight[ha]] != NONE:
            ha += 1
        while hb < tb and codes[diagonal[hb]] != NONE:
            hb += 1
        if ha < ta:
            if hb < tb and out[diagonal[hb]] < out[straight[ha]]:
                u = diagonal[hb]
                hb += 1
            else:
                u = straight[ha]
                ha += 1
        elif hb < tb:
            u = diagonal[hb]
            hb += 1
        else:
            return True
        code = NONE


def _value_at(codes, offs, costs, v, stack):  # pragma: no cover - compiled
    """The distance of cell ``v``: the steps of its chain of codes added up from the source,
    in the order the search added them (so the same float)."""
    if codes[v] == NONE:
        return np.inf
    n = 0
    u = v
    while codes[u] != SOURCE:
        k = codes[u]
        stack[n] = k
        n += 1
        u += offs[k]
    d = 0.0
    for i in range(n - 1, -1, -1):
        d = d + costs[stack[i]]
    return d


def _value_from_rows(codes, offs, costs, drow, rows, every, width, v, stack):  # pragma: no cover
    """:func:`_value_at` that stops at the first cell of its chain in a kept row: ``rows``
    holds the distances of rows 0, ``every``, 2 ``every``, ... (``drow[k]``: the rows move k
    goes down). From that cell on, the steps are added as the search added them, so the
    value is the same float; the walk is at most as long as the chain."""
    if codes[v] == NONE:
        return np.inf
    n = 0
    u = v
    r = v // width
    while r % every != 0:
        k = codes[u]
        if k == SOURCE:
            break
        stack[n] = k
        n += 1
        u += offs[k]
        r += drow[k]
    d = rows[r // every, u - r * width] if r % every == 0 else 0.0  # else: at the source
    for i in range(n - 1, -1, -1):
        d = d + costs[stack[i]]
    return d


def _decode_into(codes, offs, costs, out, stack):  # pragma: no cover - compiled
    """The whole field from its codes (each cell's chain walked once)."""
    out[:] = np.nan
    for v in range(codes.size):
        if codes[v] == NONE:
            out[v] = np.inf
            continue
        if not np.isnan(out[v]):
            continue
        n = 0
        u = v
        while codes[u] != SOURCE and np.isnan(out[u]):
            stack[n] = u
            n += 1
            u += offs[codes[u]]
        d = 0.0 if codes[u] == SOURCE else out[u]
        if codes[u] == SOURCE:
            out[u] = 0.0
        for i in range(n - 1, -1, -1):
            c = stack[i]
            d = d + costs[codes[c]]
            out[c] = d


def _follow_codes(codes, offs, start, out):  # pragma: no cover - compiled
    """The chain of flat cells from ``start`` to the source along the codes (the steepest
    descent) into ``out``; returns its length (``out`` holds one entry a cell and more)."""
    u = start
    out[0] = u
    n = 1
    while codes[u] != SOURCE:
        u += offs[codes[u]]
        out[n] = u
        n += 1
    return n


def _descend_into(masks, offs, costs, field, start, out):  # pragma: no cover - compiled
    """Fill ``out`` with the chain from ``start``; returns its length, -1 if the descent does
    not reach 0 within ``out.size`` cells (not a field of this grid)."""
    u = start
    out[0] = u
    n = 1
    while field[u] != 0.0:
        if n == out.size:
            return -1
        best = np.inf
        best_v = -1
        m = masks[u]
        for k in range(8):
            if (m >> k) & 1:
                d = costs[k] + field[u + offs[k]]
                if d < best:
                    best = d
                    best_v = u + offs[k]
        u = best_v
        out[n] = u
        n += 1
    return n


def _grid_polyline(chain, width, cell_m):  # pragma: no cover - compiled
    """The arrays of :meth:`planning.paths.Path.from_flat_indices` of the flat cells
    ``chain`` in one pass, with the float operations of its numpy form (so the same bits):
    rows and columns (``divmod``), waypoints at the cell centres, cumulative arc lengths
    (``hypot`` of each step added in order, as ``cumsum`` adds), and the waypoints that
    :meth:`Path.simplified_waypoints` keeps on a grid route (the first, the last, and each
    where the step changes). The last value says whether the chain is a grid
    route (every step to one of the 8 neighbours); if not, the kept waypoints mean nothing.
    Returns (rows, cols, waypoints, cumulative, kept waypoints, grid route)."""
    n = chain.size
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    wp = np.empty((n, 2), dtype=np.float64)
    cum = np.empty(n, dtype=np.float64)
    keep = np.empty(n, dtype=np.int64)
    for i in range(n):
        r = chain[i] // width
        c = chain[i] - r * width
        rows[i] = r
        cols[i] = c
        wp[i, 0] = (c + 0.5) * cell_m
        wp[i, 1] = (r + 0.5) * cell_m
    grid = True
    if n > 0:
        cum[0] = 0.0
    for i in range(1, n):
        cum[i] = cum[i - 1] + math.hypot(wp[i, 0] - wp[i - 1, 0], wp[i, 1] - wp[i - 1, 1])
        dr = rows[i] - rows[i - 1]
        dc = cols[i] - cols[i - 1]
        if dr < -1 or dr > 1 or dc < -1 or dc > 1 or (dr == 0 and dc == 0):
            grid = False
    k = 0
    if n > 0:
        keep[0] = 0
        k = 1
    for i in range(1, n - 1):
        if (
            rows[i + 1] - rows[i] != rows[i] - rows[i - 1]
            or cols[i + 1] - cols[i] != cols[i] - cols[i - 1]
        ):
            keep[k] = i
            k += 1
    if n > 1:
        keep[k] = n - 1
        k += 1
    kept = np.empty((k, 2), dtype=np.float64)
    for j in range(k):
        kept[j, 0] = wp[keep[j], 0]
        kept[j, 1] = wp[keep[j], 1]
    return rows, cols, wp, cum, kept, grid


if NUMBA:
    _jit = _numba.njit(cache=True, nogil=True)
    field_tree = _jit(_field_tree)
    value_at = _jit(_value_at)
    value_from_rows = _jit(_value_from_rows)
    decode_into = _jit(_decode_into)
    follow_codes = _jit(_follow_codes)
    descend_into = _jit(_descend_into)
    grid_polyline = _jit(_grid_polyline)

    @_jit
    def values_from_rows(
        codes, offs, costs, drow, rows, every, width, vs, stack, out
    ):  # pragma: no cover
        """``value_from_rows`` of each flat cell of ``vs`` into ``out``, in one call."""
        for i in range(vs.size):
            out[i] = value_from_rows(codes, offs, costs, drow, rows, every, width, vs[i], stack)

    @_jit
    def follow_polyline(codes, offs, start, chain, width, cell_m):  # pragma: no cover
        """``follow_codes`` then ``grid_polyline`` of the chain, in one call (a descent's
        path costs one dispatch into compiled code instead of two)."""
        n = follow_codes(codes, offs, start, chain)
        return grid_polyline(chain[:n], width, cell_m)
else:  # pragma: no cover
    field_tree = value_at = value_from_rows = decode_into = follow_codes = None  # type: ignore[assignment]
    descend_into = grid_polyline = follow_polyline = values_from_rows = None  # type: ignore[assignment]
