"""Polyline paths in metres, with fast arc-length queries.

A :class:`Path` is what robots follow: waypoints ``(x, y)`` in metres (x along columns, y along
rows, see :mod:`planning.grid`), the cumulative arc length at every waypoint, and optionally
the grid cells the route visits. Queries by arc length ``s`` (metres) use binary search on the
cumulative lengths, so ``position_at`` costs O(log n) and a few float operations.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from itertools import repeat
from typing import TYPE_CHECKING, overload

import numpy as np

from . import kernels
from .grid import Cell

if TYPE_CHECKING:
    from .grid import OccupancyGrid


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)  # what a.flags.writeable = False does, without a flags object
    return a


class CellRoute(Sequence[Cell]):
    """The cells of a route given as flat indices (``row * width + col``), as a read-only
    sequence of :class:`Cell`, each made when it is read: a plant reads one or two cells of a
    leg of hundreds. Equal to any sequence of the same cells (a tuple, a list, another route).
    """

    __slots__ = ("_rows", "_cols")

    def __init__(self, rows: np.ndarray, cols: np.ndarray) -> None:
        self._rows = rows
        self._cols = cols

    def __len__(self) -> int:
        return int(self._rows.size)

    @overload
    def __getitem__(self, i: int) -> Cell: ...
    @overload
    def __getitem__(self, i: slice) -> tuple[Cell, ...]: ...
    def __getitem__(self, i: int | slice) -> Cell | tuple[Cell, ...]:
        if isinstance(i, slice):
            return self._cells(self._rows[i], self._cols[i])
        return Cell(int(self._rows[i]), int(self._cols[i]))

    def __iter__(self) -> Iterator[Cell]:
        return iter(self._cells(self._rows, self._cols))

    @staticmethod
    def _cells(rows: np.ndarray, cols: np.ndarray) -> tuple[Cell, ...]:
        # tuple.__new__ straight from C: a Cell each without NamedTuple's Python __new__
        pairs = zip(rows.tolist(), cols.tolist(), strict=True)
        return tuple(map(tuple.__new__, repeat(Cell), pairs))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, CellRoute):
            return np.array_equal(self._rows, other._rows) and np.array_equal(
                self._cols, other._cols
            )
        if isinstance(other, Sequence) and not isinstance(other, str):
            return tuple(self) == tuple(other)
        return NotImplemented

    def __hash__(self) -> int:
        return hash(tuple(self))

    def __repr__(self) -> str:
        return f"CellRoute(n={len(self)})"


@dataclass(frozen=True, eq=False)
class Path:
    """A polyline of ``n >= 1`` waypoints in metres.

    ``cells`` is the sequence of grid cells the route visits (empty for a continuous path):
    a tuple, or a :class:`CellRoute` for paths made from flat indices (searches, descents);
    for a path made by :meth:`from_cells` it matches the waypoints one to one, but after
    :meth:`simplified`, :meth:`prepend` or smoothing it is only the route's cell sequence.
    ``length_m`` and ``cumulative`` (arc length in metres at each waypoint) are computed from
    the waypoints. Paths compare by identity (``eq=False``; the fields are arrays); compare
    geometry with ``np.array_equal(p.waypoints, q.waypoints)``.
    """

    waypoints: np.ndarray
    cells: Sequence[Cell] = ()
    length_m: float = field(init=False)
    cumulative: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        wp = np.array(self.waypoints, dtype=np.float64, copy=True).reshape(-1, 2)
        if wp.shape[0] < 1:
            raise ValueError("a Path needs at least one waypoint")
        if not np.isfinite(wp).all():
            raise ValueError("Path waypoints must be finite")
        seg = np.hypot(*np.diff(wp, axis=0).T) if wp.shape[0] > 1 else np.zeros(0)
        cum = np.concatenate(([0.0], np.cumsum(seg)))
        object.__setattr__(self, "waypoints", _readonly(wp))
        object.__setattr__(self, "cells", tuple([Cell(int(r), int(c)) for r, c in self.cells]))
        object.__setattr__(self, "cumulative", _readonly(cum))
        object.__setattr__(self, "length_m", float(cum[-1]))

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_cells(cls, grid: OccupancyGrid, cells: Sequence[Cell]) -> Path:
        """Path through the centres of ``cells`` (a non-empty sequence) of ``grid``."""
        arr = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        wp = (arr[:, ::-1] + 0.5) * grid.cell_m
        return cls(wp, tuple(cells))

    @classmethod
    def from_flat_indices(cls, grid: OccupancyGrid, chain: Sequence[int]) -> Path:
        """:meth:`from_cells` of the cells at flat indices ``chain`` (``row * W + col``).

        The same waypoints, bit for bit, built with a few array operations; the cells are a
        :class:`CellRoute` (made when read)."""
        idx = np.asarray(chain, dtype=np.int64)
        if kernels.grid_polyline is not None and idx.ndim == 1 and idx.size:
            # one compiled pass (the same bits as the numpy form below), which also finds
            # the waypoints simplified_waypoints keeps
            return cls._from_polyline(*kernels.grid_polyline(idx, grid.width, float(grid.cell_m)))
        rows, cols = np.divmod(idx, grid.width)
        wp = np.empty((idx.size, 2), dtype=np.float64)
        wp[:, 0] = (cols + 0.5) * grid.cell_m
        wp[:, 1] = (rows + 0.5) * grid.cell_m
        path = cls._trusted(wp, CellRoute(_readonly(rows), _readonly(cols)))
        object.__setattr__(path, "_grid_route", True)  # one cell a waypoint, unit steps
        return path

    @classmethod
    def _from_polyline(
        cls,
        rows: np.ndarray,
        cols: np.ndarray,
        wp: np.ndarray,
        cum: np.ndarray,
        kept: np.ndarray,
        grid_route: bool,
    ) -> Path:
        """The Path of what :func:`planning.kernels.grid_polyline` returns (arrays taken;
        ``kept``, the simplified waypoints, is what :meth:`simplified_waypoints` returns)."""
        path = cls._trusted(wp, CellRoute(_readonly(rows), _readonly(cols)), cum)
        object.__setattr__(path, "_grid_route", True)
        if grid_route:
            object.__setattr__(path, "_simple_wp", _readonly(kept))
        return path

    @classmethod
    def _trusted(cls, wp: np.ndarray, cells: Sequence[Cell], cum: np.ndarray | None = None) -> Path:
        """A Path of finite (n, 2) float64 ``wp`` (taken, not copied) and a tuple of
        :class:`Cell` (or a :class:`CellRoute`): what ``__init__`` computes, without
        re-checking or converting. ``cum``: its cumulative lengths, if already computed."""
        self = object.__new__(cls)
        if cum is None:
            seg = np.hypot(*np.diff(wp, axis=0).T) if wp.shape[0] > 1 else np.zeros(0)
            cum = np.concatenate(([0.0], np.cumsum(seg)))
        object.__setattr__(self, "waypoints", _readonly(wp))
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "cumulative", _readonly(cum))
        object.__setattr__(self, "length_m", float(cum[-1]))
        return self

    @classmethod
    def from_waypoints(
        cls, waypoints: np.ndarray | Sequence[Sequence[float]], cells: Sequence[Cell] = ()
    ) -> Path:
        """Path through ``waypoints`` ((n, 2) metres), optionally with its route cells."""
        return cls(np.asarray(waypoints, dtype=np.float64), tuple(cells))

    # -- endpoints ---------------------------------------------------------------------------
    @property
    def start(self) -> tuple[float, float]:
        """First waypoint ``(x, y)`` in metres."""
        return (float(self.waypoints[0, 0]), float(self.waypoints[0, 1]))

    @property
    def end(self) -> tuple[float, float]:
        """Last waypoint ``(x, y)`` in metres."""
        return (float(self.waypoints[-1, 0]), float(self.waypoints[-1, 1]))

    def __len__(self) -> int:
        return int(self.waypoints.shape[0])

    # -- arc-length queries ------------------------------------------------------------------
    @cached_property
    def _cum_list(self) -> list[float]:
        # bisect on a list beats np.searchsorted for one scalar by ~10x (no array boxing);
        # positions_at below uses np.searchsorted for vectors.
        return self.cumulative.tolist()

    @cached_property
    def _wp_list(self) -> list[list[float]]:
        return self.waypoints.tolist()

    def segment_index_at(self, s: float) -> int:
        """Index i of the segment ``waypoints[i] -> waypoints[i+1]`` holding arc length ``s``.

        ``s`` (metres) is clamped to ``[0, length_m]``; at a waypoint the following segment
        is returned, at the end the last one; zero-length segments are skipped. A one-point
        path returns 0.
        """
        cum = self._cum_list
        n = len(cum)
        if n < 2:
            return 0
        i = bisect.bisect_right(cum, s) - 1
        return min(max(i, 0), n - 2)

    def position_at(self, s: float) -> tuple[float, float]:
        """Position ``(x, y)`` in metres at arc length ``s`` metres (clamped to the path)."""
        cum = self._cum_list
        wp = self.waypoints
        i = bisect.bisect_right(cum, s) - 1
        if i < 0:
            x, y = wp[0].tolist()
            return (x, y)
        if i >= len(cum) - 1:
            x, y = wp[-1].tolist()
            return (x, y)
        c0 = cum[i]
        t = (s - c0) / (cum[i + 1] - c0)  # > 0 length: bisect_right skips empty segments
        x0, y0, x1, y1 = wp[i : i + 2].ravel().tolist()  # two points: no list of all of them
        return (x0 + t * (x1 - x0), y0 + t * (y1 - y0))

    def positions_at(self, s: np.ndarray | Sequence[float]) -> np.ndarray:
        """Vectorised :meth:`position_at`: (k, 2) positions in metres for k arc lengths."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length_m)
        cum, wp = self.cumulative, self.waypoints
        if len(cum) < 2:
            return np.repeat(wp[:1], s.size, axis=0)
        i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(cum) - 2)
        span = cum[i + 1] - cum[i]
        t = np.divide(s - cum[i], span, out=np.ones_like(s), where=span > 0)
        return wp[i] + t[:, None] * (wp[i + 1] - wp[i])

    def heading_at(self, s: float) -> float:
        """Heading in radians (``atan2(dy, dx)``) of the segment at arc length ``s``."""
        i = self.segment_index_at(s)
        if len(self) < 2:
            return 0.0
        (x0, y0), (x1, y1) = self._wp_list[i], self._wp_list[i + 1]
        return math.atan2(y1 - y0, x1 - x0)

    # -- derived paths -----------------------------------------------------------------------
    def remaining_from(self, s: float) -> Path:
        """The part of the path after arc length ``s``, starting exactly at ``position_at(s)``.

        Its length is ``length_m - clamp(s)`` and its geometry after the first point is the
        original's. ``cells`` keeps the route cells from the segment holding ``s`` onwards.
        """
        p = self.position_at(s)
        if len(self) < 2 or s >= self.length_m:
            return Path(np.array([p]), self.cells[-1:])
        i = self.segment_index_at(max(s, 0.0))
        wp = np.vstack((np.array([p]), self.waypoints[i + 1 :]))
        cells = self.cells[i:] if len(self.cells) == len(self) else self.cells
        return Path(wp, cells)

    def prepend(self, xy: tuple[float, float] | Sequence[float]) -> Path:
        """This path with a straight segment from ``xy`` (metres) to its first waypoint.

        If ``xy`` already is the first waypoint the path is returned unchanged.
        """
        first = self.waypoints[0]
        if float(xy[0]) == first[0] and float(xy[1]) == first[1]:
            return self
        wp = np.vstack((np.array([[float(xy[0]), float(xy[1])]]), self.waypoints))
        if not np.isfinite(wp[0]).all():
            raise ValueError("Path waypoints must be finite")
        return Path._trusted(wp, self.cells)

    def simplified(self, tol: float = 1e-9) -> Path:
        """Same geometry and length with collinear interior waypoints (and repeats) dropped.

        A waypoint is dropped if it lies on the segment between its kept predecessor and its
        successor, within ``tol`` metres times the segment length, heading the same way.
        """
        if len(self) < 3:
            return self
        return Path._trusted(self.simplified_waypoints(tol), self.cells)

    def simplified_waypoints(self, tol: float = 1e-9) -> np.ndarray:
        """The (k, 2) waypoints of :meth:`simplified` (without building its Path).

        Vectorised: the waypoints kept when each is compared with its own predecessor are
        checked once against the rule as stated (each with its kept predecessor); where they
        agree, which is always the case on grid paths, that is the answer, else the rule is
        applied point by point."""
        wp = self.waypoints
        n = wp.shape[0]
        if n < 3:
            return wp
        if self.__dict__.get("_grid_route") and 1e-12 <= tol <= 0.5:
            kept = self.__dict__.get("_simple_wp")
            if kept is not None:  # found by the compiled from_flat_indices (read-only)
                return kept
            return self._simplified_grid_route()
        step = wp[1:] - wp[:-1]  # step[i] = wp[i+1] - wp[i]
        v = step[1:]  # from each interior waypoint to its successor
        v_norm = np.hypot(v[:, 0], v[:, 1])
        keep = self._kept(step[:-1], v, v_norm, tol)
        # the same rule with u measured from the kept predecessor of each interior waypoint
        kept_idx = np.flatnonzero(keep) + 1  # indices into wp of the kept interior points
        anchor = np.zeros(n - 2, dtype=np.int64)
        inner = kept_idx[kept_idx < n - 2]
        anchor[inner] = inner
        anchor = np.maximum.accumulate(anchor)  # kept predecessor of interior point i + 1
        if not np.array_equal(self._kept(wp[1:-1] - wp[anchor], v, v_norm, tol), keep):
            return self._simplified_loop(tol).waypoints
        last = wp[kept_idx[-1]] if kept_idx.size else wp[0]
        if kept_idx.size and last[0] == wp[-1, 0] and last[1] == wp[-1, 1]:
            return wp[np.concatenate(([0], kept_idx))]
        return wp[np.concatenate(([0], kept_idx, [n - 1]))]

    def _simplified_grid_route(self) -> np.ndarray:
        """:meth:`simplified_waypoints` of a path through adjacent grid cells, one waypoint a
        cell (:meth:`from_flat_indices`): the rule keeps exactly the cells where the step
        changes, for any ``tol`` in [1e-12, 0.5]. On a straight or diagonal run the cross
        product of the rule is zero or a few ulps of its scale (the run's cells are equally
        spaced), far below ``tol`` times it; where the step turns by 45 degrees or more it is
        at least ``sin 45`` times its scale;
        consecutive cells differ, so no segment is empty. Any other chain (a repeat, a jump)
        goes through the general rule."""
        route = self.cells
        assert isinstance(route, CellRoute)
        dr, dc = np.diff(route._rows), np.diff(route._cols)
        if not (
            (np.abs(dr) <= 1).all() and (np.abs(dc) <= 1).all() and ((dr != 0) | (dc != 0)).all()
        ):
            object.__setattr__(self, "_grid_route", False)
            return self.simplified_waypoints()
        turns = np.flatnonzero((dr[1:] != dr[:-1]) | (dc[1:] != dc[:-1])) + 1
        n = self.waypoints.shape[0]
        return self.waypoints[np.concatenate(([0], turns, [n - 1]))]

    @staticmethod
    def _kept(u: np.ndarray, v: np.ndarray, v_norm: np.ndarray, tol: float) -> np.ndarray:
        """Which interior points the rule keeps, given ``u`` (from the kept predecessor) and
        ``v`` (to the successor, of length ``v_norm``), the float operations of
        :meth:`_simplified_loop`."""
        ux, uy, vx, vy = u[:, 0], u[:, 1], v[:, 0], v[:, 1]
        scale = np.hypot(ux, uy) * v_norm
        drop = (scale == 0.0) | (
            (np.abs(ux * vy - uy * vx) <= tol * scale) & (ux * vx + uy * vy > 0)
        )
        return ~drop

    def _simplified_loop(self, tol: float) -> Path:
        """:meth:`simplified` point by point (the rule as stated)."""
        wp = self._wp_list
        kept = [wp[0]]
        for i in range(1, len(wp) - 1):
            (ax, ay), (bx, by), (cx, cy) = kept[-1], wp[i], wp[i + 1]
            ux, uy, vx, vy = bx - ax, by - ay, cx - bx, cy - by
            scale = math.hypot(ux, uy) * math.hypot(vx, vy)
            if scale == 0.0 or (abs(ux * vy - uy * vx) <= tol * scale and ux * vx + uy * vy > 0):
                continue
            kept.append(wp[i])
        if wp[-1] != kept[-1] or len(kept) == 1:
            kept.append(wp[-1])
        return Path(np.array(kept), self.cells)

    def __repr__(self) -> str:
        return (
            f"Path(n={len(self)}, length_m={self.length_m:.3f}, start={self.start}, end={self.end})"
        )
