"""Exact clearance tests of points and straight segments against the blocked cells.

A position is *clear* with margin ``m`` metres if the cell containing it is free and the
closed disc of radius ``m`` around it touches no blocked cell, i.e. its Euclidean distance to
every blocked square (and to the outside of the map, which counts as blocked) is greater than
``m``. A segment is clear if every point on it is; this is decided exactly (segment-to-square
distances), not by sampling. With ``m`` below half a cell, every path through cell centres
that :func:`planning.astar` returns is clear (its points keep at least ``cell_m / 2`` from
blocked squares), which is what lets smoothing always fall back to the grid path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from .grid import OccupancyGrid


class ClearanceChecker:
    """Clearance tests for one grid and one margin ``margin_m`` (metres, >= 0)."""

    def __init__(self, grid: OccupancyGrid, margin_m: float) -> None:
        if not margin_m >= 0:
            raise ValueError(f"margin_m must be >= 0 metres, got {margin_m!r}")
        self.grid = grid
        self.margin_m = float(margin_m)
        cell = grid.cell_m
        self._k = k = int(math.floor(self.margin_m / cell)) + 1  # cells a disc can reach
        # Pad by k blocked cells: the outside of the map is a wall.
        self._blocked = np.pad(~grid.passable, k, constant_values=True)
        window = sliding_window_view(self._blocked, (2 * k + 1, 2 * k + 1))
        # open_[r, c]: nothing blocked within k cells, so any point of that cell is clear.
        self._open = (~window.any(axis=(2, 3))).ravel().tolist()
        self._free = grid.passable.ravel().tolist()

    def point_ok(self, x: float, y: float) -> bool:
        """True if the point ``(x, y)`` metres is clear (see the module docstring)."""
        g = self.grid
        cell = g.cell_m
        c = math.floor(x / cell)
        r = math.floor(y / cell)
        w = g.width
        if not (0 <= r < g.height and 0 <= c < w) or not self._free[r * w + c]:
            return False
        if self._open[r * w + c]:
            return True
        k, m2, blocked = self._k, self.margin_m * self.margin_m, self._blocked
        for rr in range(r - k, r + k + 1):
            y0 = rr * cell
            dy = max(y0 - y, 0.0, y - y0 - cell)
            row = blocked[rr + k]
            for cc in range(c - k, c + k + 1):
                if row[cc + k]:
                    x0 = cc * cell
                    dx = max(x0 - x, 0.0, x - x0 - cell)
                    if dx * dx + dy * dy <= m2:
                        return False
        return True

    def segment_ok(self, p: Sequence[float], q: Sequence[float]) -> bool:
        """True if every point of the segment ``p -> q`` (metres) is clear."""
        if not (self.point_ok(p[0], p[1]) and self.point_ok(q[0], q[1])):
            return False
        boxes = self._boxes_near(p, q)
        if boxes.shape[0] == 0:
            return True
        return bool((_segment_box_distance(p, q, boxes) > self.margin_m).all())

    def path_ok(self, waypoints: np.ndarray) -> bool:
        """True if every segment of the polyline ``waypoints`` ((n, 2) metres) is clear."""
        pts = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2).tolist()
        if len(pts) == 1:
            return self.point_ok(*pts[0])
        return all(self.segment_ok(a, b) for a, b in zip(pts, pts[1:], strict=False))

    def _boxes_near(self, p, q) -> np.ndarray:
        """(k, 4) squares ``x0, y0, x1, y1`` of blocked cells near the segment's bounding box."""
        cell, k, m = self.grid.cell_m, self._k, self.margin_m
        c0 = math.floor((min(p[0], q[0]) - m) / cell)
        c1 = math.floor((max(p[0], q[0]) + m) / cell)
        r0 = math.floor((min(p[1], q[1]) - m) / cell)
        r1 = math.floor((max(p[1], q[1]) + m) / cell)
        sub = self._blocked[r0 + k : r1 + k + 1, c0 + k : c1 + k + 1]
        rows, cols = np.nonzero(sub)
        x0 = (cols + c0) * cell
        y0 = (rows + r0) * cell
        return np.column_stack((x0, y0, x0 + cell, y0 + cell)).astype(np.float64)


def _segment_box_distance(p, q, boxes: np.ndarray) -> np.ndarray:
    """Euclidean distance between segment ``p -> q`` and each axis-aligned box (k, 4)."""
    px, py = p
    dx, dy = q[0] - px, q[1] - py
    x0, y0, x1, y1 = boxes.T
    hit = _segment_hits_boxes(px, py, dx, dy, x0, y0, x1, y1)
    # Disjoint convex sets in the plane: the closest pair involves a vertex of one of them.
    d_ends = np.minimum(_point_box(px, py, boxes), _point_box(q[0], q[1], boxes))
    seg2 = dx * dx + dy * dy
    best = d_ends
    for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        if seg2 > 0:
            t = np.clip(((cx - px) * dx + (cy - py) * dy) / seg2, 0.0, 1.0)
        else:
            t = np.zeros_like(cx)
        best = np.minimum(best, np.hypot(px + t * dx - cx, py + t * dy - cy))
    return np.where(hit, 0.0, best)


def _point_box(x: float, y: float, boxes: np.ndarray) -> np.ndarray:
    ddx = np.maximum(np.maximum(boxes[:, 0] - x, x - boxes[:, 2]), 0.0)
    ddy = np.maximum(np.maximum(boxes[:, 1] - y, y - boxes[:, 3]), 0.0)
    return np.hypot(ddx, ddy)


def _segment_hits_boxes(px, py, dx, dy, x0, y0, x1, y1) -> np.ndarray:
    """Liang-Barsky slab test: does the segment meet each closed box?"""
    lo = np.zeros_like(x0)
    hi = np.ones_like(x0)
    for p0, d, a, b in ((px, dx, x0, x1), (py, dy, y0, y1)):
        if d == 0.0:
            inside = (a <= p0) & (p0 <= b)
            lo = np.where(inside, lo, 2.0)  # an empty interval
        else:
            ta, tb = (a - p0) / d, (b - p0) / d
            lo = np.maximum(lo, np.minimum(ta, tb))
            hi = np.minimum(hi, np.maximum(ta, tb))
    return lo <= hi
