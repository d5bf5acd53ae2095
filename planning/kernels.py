"""Compiled grid kernels (numba): exact distance fields, kept as parent codes, and descents.

``field_tree`` computes the same float64 field as ``scipy.sparse.csgraph.dijkstra`` on
:meth:`OccupancyGrid.csgraph`, bit for bit, several times faster, and beside it the move that
last lowered each cell (one byte a cell). Those parent codes are all a cache needs to keep:
a cell's distance is the sum of its chain's steps added from the source outwards, which is
the very float the search computed (``value_at``, ``decode_into``), so a field costs an
eighth of its float64 size and nothing is lost. Why scipy's bits agree: for
positive weights, the distances any label-setting search produces are the unique solution of
``d[v] = min over neighbours u of fl(d[u] + w(u, v))`` with ``d[source] = 0`` (by induction
over the nodes in increasing ``d``: each value is the minimum over neighbours of smaller value,
all known by then, and ``fl(x + w)`` is monotone in x), whatever the order of equal keys.
Here the keys go into buckets of width ``cell_m / 2`` (half the cheapest step): a step adds at
least ``cell_m``, i.e. at least two buckets, so no node can improve another of its own bucket
and a whole bucket is final once the buckets before it are done (Dial's algorithm). Within a
bucket the order does not matter, so the buckets are plain stacks; a node pushed again after an
improvement is skipped when its stale entry comes up.

``descend_into`` is :func:`planning.fields.descend` compiled: from each cell, the neighbour n
minimising ``step_cost + field[n]``, the first in :data:`planning.grid.MOVES` order on ties;
``descend_tree`` is the same on parent codes, decoding the values it reads as it goes.

Both kernels run only when numba imports; :mod:`planning.fields` falls back to scipy and to
the Python descent otherwise (same results, slower). ``NUMBA`` says which is in use.
"""

from __future__ import annotations

import numpy as np

try:  # numba is a dependency; the fallback keeps a broken install usable
    import numba as _numba
except ImportError:  # pragma: no cover - exercised only without numba
    _numba = None  # type: ignore[assignment]

NUMBA = _numba is not None


SOURCE = 8  # parent code of the source cell
NONE = 255  # parent code of a cell with no path (blocked or cut off)


def _field_tree(masks, offs, costs, source, bucket_w, out, parents):  # pragma: no cover
    """Distances into ``out`` (float64) and, into ``parents`` (uint8), the move k whose step
    last lowered each cell's distance: ``out[v] == out[v - offs[k]] + costs[k]`` exactly."""
    n = masks.size
    out[:] = np.inf
    parents[:] = NONE
    out[source] = 0.0
    parents[source] = SOURCE
    done = np.zeros(n, dtype=np.bool_)
    ring = 4  # a step adds at most 2 sqrt2 < 3 buckets: four live buckets suffice
    cap = np.full(ring, 1024, dtype=np.int64)
    size = np.zeros(ring, dtype=np.int64)
    stacks = [np.empty(1024, dtype=np.int64) for _ in range(ring)]
    stacks[0][0] = source
    size[0] = 1
    pending = 1
    b = 0
    while pending > 0:
        slot = b % ring
        while size[slot] > 0:
            size[slot] -= 1
            pending -= 1
            u = stacks[slot][size[slot]]
            if done[u] or np.int64(np.floor(out[u] / bucket_w)) != b:
                continue  # settled already, or a stale entry of an improved node
            done[u] = True
            du = out[u]
            m = masks[u]
            for k in range(8):
                if (m >> k) & 1:
                    v = u + offs[k]
                    if done[v]:
                        continue
                    dv = du + costs[k]
                    if dv < out[v]:
                        out[v] = dv
                        parents[v] = k
                        t = np.int64(np.floor(dv / bucket_w)) % ring
                        if size[t] == cap[t]:
                            grown = np.empty(cap[t] * 2, dtype=np.int64)
                            grown[: cap[t]] = stacks[t]
                            stacks[t] = grown
                            cap[t] *= 2
                        stacks[t][size[t]] = v
                        size[t] += 1
                        pending += 1
        b += 1


def _value_at(parents, offs, costs, v, stack):  # pragma: no cover - compiled
    """The distance of cell ``v``: the steps of its parent chain added up from the source, in
    the order the search added them (so the same float)."""
    if parents[v] == NONE:
        return np.inf
    n = 0
    u = v
    while parents[u] != SOURCE:
        k = parents[u]
        stack[n] = k
        n += 1
        u -= offs[k]
    d = 0.0
    for i in range(n - 1, -1, -1):
        d = d + costs[stack[i]]
    return d


def _memo_value(parents, offs, costs, v, memo, touched, count, stack):  # pragma: no cover
    """:func:`_value_at` with the values of the chain kept in ``memo`` (NaN = not known; the
    cells set are listed in ``touched[:count[0]]`` so the caller can clear them)."""
    if parents[v] == NONE:
        return np.inf
    n = 0
    u = v
    while parents[u] != SOURCE and np.isnan(memo[u]):
        stack[n] = u
        n += 1
        u -= offs[parents[u]]
    d = 0.0 if parents[u] == SOURCE else memo[u]
    for i in range(n - 1, -1, -1):
        c = stack[i]
        d = d + costs[parents[c]]
        memo[c] = d
        touched[count[0]] = c
        count[0] += 1
    return d


def _decode_into(parents, offs, costs, out, stack):  # pragma: no cover - compiled
    """The whole field from its parent codes (each cell's chain walked once)."""
    out[:] = np.nan
    for v in range(parents.size):
        if parents[v] == NONE:
            out[v] = np.inf
            continue
        if not np.isnan(out[v]):
            continue
        n = 0
        u = v
        while parents[u] != SOURCE and np.isnan(out[u]):
            stack[n] = u
            n += 1
            u -= offs[parents[u]]
        d = 0.0 if parents[u] == SOURCE else out[u]
        if parents[u] == SOURCE:
            out[u] = 0.0
        for i in range(n - 1, -1, -1):
            c = stack[i]
            d = d + costs[parents[c]]
            out[c] = d


def _descend_tree(
    parents, masks, offs, costs, start, memo, touched, stack, out
):  # pragma: no cover
    """The steepest descent of :func:`_descend_into` on a field given by parent codes; the
    values it reads are decoded on the way and ``memo`` is left all NaN again. Returns the
    chain length, -1 if ``out`` is too short."""
    count = np.zeros(1, dtype=np.int64)
    u = start
    out[0] = u
    n = 1
    ok = True
    while _memo_value(parents, offs, costs, u, memo, touched, count, stack) != 0.0:
        if n == out.size:
            ok = False
            break
        best = np.inf
        best_v = -1
        m = masks[u]
        for k in range(8):
            if (m >> k) & 1:
                d = costs[k] + _memo_value(
                    parents, offs, costs, u + offs[k], memo, touched, count, stack
                )
                if d < best:
                    best = d
                    best_v = u + offs[k]
        u = best_v
        out[n] = u
        n += 1
    for i in range(count[0]):
        memo[touched[i]] = np.nan
    return n if ok else -1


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


if NUMBA:
    _jit = _numba.njit(cache=True, nogil=True)
    field_tree = _jit(_field_tree)
    value_at = _jit(_value_at)
    _memo_value = _jit(_memo_value)
    decode_into = _jit(_decode_into)
    descend_tree = _jit(_descend_tree)
    descend_into = _jit(_descend_into)
else:  # pragma: no cover
    field_tree = value_at = decode_into = descend_tree = descend_into = None  # type: ignore[assignment]
