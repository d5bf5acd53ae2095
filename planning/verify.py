"""Recompute the optimal lengths of MovingAI scenario rows (the ``check`` command's core)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from .grid import OccupancyGrid
from .movingai import ScenarioRow
from .search import astar_length


@dataclass(frozen=True)
class RowCheck:
    """One recomputed row: ``expected`` from the file and ``got``, both in cells."""

    row: ScenarioRow
    got: float

    @property
    def error(self) -> float:
        """The absolute difference between our length and the file's optimal one."""
        return abs(self.got - self.row.optimal_length)


@dataclass(frozen=True)
class CheckReport:
    """All rows of one check; ``seconds`` is the wall time of the recomputation."""

    checks: tuple[RowCheck, ...]
    seconds: float
    method: str

    def mismatches(self, tol: float = 1e-6) -> list[RowCheck]:
        """Rows whose recomputed length differs from the file by more than ``tol`` cells."""
        return [c for c in self.checks if not c.error <= tol]  # catches NaN/inf too

    @property
    def max_error(self) -> float:
        """The largest error of any row (0 with no rows)."""
        return max((c.error for c in self.checks), default=0.0)

    @property
    def seconds_per_query(self) -> float:
        """Wall seconds per checked row."""
        return self.seconds / max(len(self.checks), 1)


def check_rows(
    grid: OccupancyGrid,
    rows: Sequence[ScenarioRow],
    method: str = "field",
    batch: int = 32,
    progress: Callable[[int, int], None] | None = None,
) -> CheckReport:
    """Recompute every row's length (in cells) with distance fields or with A*.

    ``method="field"`` groups rows by goal and runs batched Dijkstra ``batch`` goals at a
    time, so memory stays at ``batch`` fields whatever the file size. ``method="astar"``
    runs one :func:`planning.astar` per row (jump point search), ``"plain"`` the plain A*.
    ``progress(done, total)`` is called as rows are done (after each batch of goals, or
    every 50 rows of A*), and once with ``total`` at the end.
    """
    t0 = time.perf_counter()
    report = progress if progress is not None else (lambda _done, _total: None)
    if method in ("astar", "plain"):
        engine = "jps" if method == "astar" else "plain"
        got = []
        for i, r in enumerate(rows):
            got.append(astar_length(grid, r.start, r.goal, method=engine) / grid.cell_m)
            if (i + 1) % 50 == 0:
                report(i + 1, len(rows))
    elif method == "field":
        got = _field_lengths(grid, rows, batch, report)
    else:
        raise ValueError(f"method must be 'field', 'astar' or 'plain', got {method!r}")
    seconds = time.perf_counter() - t0
    report(len(rows), len(rows))
    checks = tuple(RowCheck(r, g) for r, g in zip(rows, got, strict=True))
    return CheckReport(checks, seconds, method)


def _field_lengths(
    grid: OccupancyGrid,
    rows: Sequence[ScenarioRow],
    batch: int,
    report: Callable[[int, int], None],
) -> list[float]:
    got = [float("inf")] * len(rows)
    by_goal: dict[int, list[int]] = {}
    for i, r in enumerate(rows):
        if grid.is_free(r.goal) and grid.is_free(r.start):
            by_goal.setdefault(grid.flat_index(r.goal), []).append(i)
    goals = sorted(by_goal)
    graph = grid.csgraph()
    done = len(rows) - sum(len(v) for v in by_goal.values())  # rows blocked at an end
    for k in range(0, len(goals), batch):
        chunk = goals[k : k + batch]
        fields = np.atleast_2d(dijkstra(graph, directed=True, indices=chunk))
        for goal, field in zip(chunk, fields, strict=True):
            for i in by_goal[goal]:
                got[i] = float(field[grid.flat_index(rows[i].start)]) / grid.cell_m
            done += len(by_goal[goal])
        report(done, len(rows))
    return got
