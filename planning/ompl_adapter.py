"""Sampling-based planning and smoothing with OMPL 2.x (nanobind bindings).

What the installed bindings (ompl 2.0.1) offer, found with ``dir()`` and kept in mind here:

- ``ompl.util.RNG.setSeed(seed)`` is a static function. Called again after random numbers
  were drawn it logs "Random number generation already started" at ERROR level but still
  reseeds the generator of per-instance seeds, so building a fresh SimpleSetup and planner
  after every ``setSeed`` repeats the same query exactly (tested). The log line is muted by
  raising the log level to ``LOG_NONE`` around the call.
- States come from ``space.allocState()`` and index like ``s[0]``; a plain Python callable
  works as the state validity checker (``SimpleSetup.setStateValidityChecker(fn)``).
- ``PlannerTerminationCondition(fn)`` takes a Python callable, which we use to bound the
  search by a number of planner iterations (calls of the condition), never by wall time.
  ``PathSimplifier.simplifyMax`` is not timed either; ``simplify(path, maxTime)`` and
  ``SimpleSetup.simplifySolution(t)`` are, so they are not used.
- ``PRMstar.solve`` runs its roadmap growth with timed sub-phases and checks for a solution in
  a second thread, so its answer depends on timing. For ``PRMstar`` we therefore grow the
  roadmap with ``growRoadmapPtc`` (single thread, iteration bound), let ``solve`` with an
  always-true condition only insert the start and goal milestones, and search the roadmap
  (``getPlannerData``) with our own Dijkstra.

Validity: a state is valid if it is clear (:mod:`planning.clearance`) with margin
``margin_m + resolution_m / 2``. OMPL's discrete motion validator checks states at most
``resolution_m`` apart, and distance to obstacles is 1-Lipschitz, so every point of every
accepted motion is clear with ``margin_m`` itself; the returned path is verified exactly.
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .clearance import ClearanceChecker
from .grid import Cell, OccupancyGrid
from .paths import Path
from .smoothing import smooth_path

PLANNERS = ("RRTConnect", "RRTstar", "PRMstar")
# Iteration budgets that solve the 32x32 room/maze maps reliably at a cost of about 0.1 s
# (RRTConnect, which stops at its first solution), 1-2 s (RRTstar) and 0.4 s (PRMstar) per
# query; RRTstar's rewiring in a Python-checked space is the slow part.
DEFAULT_ITERATIONS = {"RRTConnect": 20_000, "RRTstar": 10_000, "PRMstar": 1_000}


@contextmanager
def _quiet_ompl():
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        yield
    finally:
        ou.setLogLevel(level)


class OmplPlanner:
    """Continuous 2-D planner over an occupancy grid, deterministic for a given ``seed``.

    ``planner`` is one of :data:`PLANNERS`. ``margin_m`` is the clearance kept from blocked
    cells (metres), ``resolution_m`` the spacing of collision checks along a motion,
    ``range_m`` the longest tree extension (RRTConnect/RRTstar; None keeps OMPL's default),
    ``max_iterations`` the search budget (default :data:`DEFAULT_ITERATIONS`; RRTConnect stops
    at its first solution within it, RRTstar and PRMstar spend it all, they keep improving),
    ``interpolation_m`` the spacing of the returned waypoints (default one cell).
    ``resolution_m`` defaults to a tenth of a cell, so states are checked with
    ``margin_m + 0.05 * cell_m``: with ``margin_m`` near half a cell, 1-cell corridors close.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        planner: str = "RRTConnect",
        margin_m: float = 0.2,
        seed: int = 0,
        max_iterations: int | None = None,
        resolution_m: float | None = None,
        range_m: float | None = None,
        interpolation_m: float | None = None,
    ) -> None:
        if planner not in PLANNERS:
            raise ValueError(f"planner must be one of {PLANNERS}, got {planner!r}")
        if max_iterations is None:
            max_iterations = DEFAULT_ITERATIONS[planner]
        if max_iterations < 1:
            raise ValueError("max_iterations must be >= 1")
        self.grid = grid
        self.planner = planner
        self.margin_m = float(margin_m)
        self.seed = int(seed)
        self.max_iterations = int(max_iterations)
        self.resolution_m = float(resolution_m or 0.1 * grid.cell_m)
        self.range_m = range_m if range_m is not None else 8.0 * grid.cell_m
        self.interpolation_m = float(interpolation_m or grid.cell_m)
        self.checker = ClearanceChecker(grid, self.margin_m)
        self._inflated = ClearanceChecker(grid, self.margin_m + 0.5 * self.resolution_m)

    # -- OMPL plumbing -------------------------------------------------------------------
    def _setup(self) -> og.SimpleSetup:
        """Fresh space + SimpleSetup, built after reseeding so RNG instances repeat."""
        with _quiet_ompl():
            ou.RNG.setSeed(max(self.seed, 1))  # OMPL rejects seed 0
        g = self.grid
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, 0.0)
        bounds.setHigh(0, g.width * g.cell_m)
        bounds.setLow(1, 0.0)
        bounds.setHigh(1, g.height * g.cell_m)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        point_ok = self._inflated.point_ok
        ss.setStateValidityChecker(lambda s: point_ok(s[0], s[1]))
        space.setLongestValidSegmentFraction(self.resolution_m / space.getMaximumExtent())
        self._space = space
        return ss

    def _state(self, xy: tuple[float, float]):
        s = self._space.allocState()
        s[0], s[1] = float(xy[0]), float(xy[1])
        return s

    def _iteration_budget(self) -> ob.PlannerTerminationCondition:
        calls = [0]
        budget = self.max_iterations

        def spent() -> bool:
            calls[0] += 1
            return calls[0] > budget

        return ob.PlannerTerminationCondition(spent)

    @staticmethod
    def _to_path(pg: og.PathGeometric) -> Path:
        return Path.from_waypoints([(s[0], s[1]) for s in pg.getStates()])

    def _interpolate(self, pg: og.PathGeometric) -> None:
        count = int(math.ceil(pg.length() / self.interpolation_m)) + 1
        if count > pg.getStateCount():
            pg.interpolate(count)

    # -- public API ----------------------------------------------------------------------
    def plan(self, start: Cell, goal: Cell) -> Path | None:
        """Path between the centres of ``start`` and ``goal``, or None if none was found.

        None also when an endpoint is not clear with the (inflated) margin. Same planner,
        seed and query give the same waypoints.
        """
        return self.plan_xy(self.grid.cell_center_xy(start), self.grid.cell_center_xy(goal))

    def plan_xy(self, start_xy: tuple[float, float], goal_xy: tuple[float, float]) -> Path | None:
        """Like :meth:`plan` between two positions in metres."""
        if not (self._inflated.point_ok(*start_xy) and self._inflated.point_ok(*goal_xy)):
            return None
        ss = self._setup()
        ss.setStartAndGoalStates(self._state(start_xy), self._state(goal_xy))
        si = ss.getSpaceInformation()
        solve = self._solve_prm if self.planner == "PRMstar" else self._solve_tree
        pg = solve(ss, si)
        if pg is None:
            return None
        with _quiet_ompl():
            og.PathSimplifier(si).simplifyMax(pg)
        self._interpolate(pg)
        path = self._to_path(pg)
        return path if self.checker.path_ok(path.waypoints) else None

    def _solve_tree(self, ss: og.SimpleSetup, si) -> og.PathGeometric | None:
        planner = getattr(og, self.planner)(si)
        if self.range_m:
            planner.setRange(float(self.range_m))
        ss.setPlanner(planner)
        budget = self._iteration_budget()
        if self.planner == "RRTConnect":  # not optimising: its first solution is the answer
            budget = ob.plannerOrTerminationCondition(
                budget, ob.exactSolnPlannerTerminationCondition(ss.getProblemDefinition())
            )
        with _quiet_ompl():
            ss.solve(budget)
        if not ss.haveExactSolutionPath():
            return None
        return og.PathGeometric(ss.getSolutionPath())

    def _solve_prm(self, ss: og.SimpleSetup, si) -> og.PathGeometric | None:
        planner = og.PRMstar(si)
        ss.setPlanner(planner)
        with _quiet_ompl():
            ss.setup()
            planner.growRoadmapPtc(self._iteration_budget())
            ss.solve(ob.plannerAlwaysTerminatingCondition())  # inserts start/goal only
        data = ob.PlannerData(si)
        planner.getPlannerData(data)
        if data.numStartVertices() == 0 or data.numGoalVertices() == 0:
            return None
        return _roadmap_path(si, data)

    def smooth(self, path: Path) -> Path:
        """Shortcut and B-spline smoothing of ``path`` with OMPL, then interpolation.

        Start and end are kept; every segment of the result is verified clear with
        ``margin_m``. If OMPL's result fails that test, the grid line-of-sight smoothing
        (:func:`planning.smooth_path`) is returned instead.
        """
        if len(path) < 3:
            return path
        ss = self._setup()
        si = ss.getSpaceInformation()
        si.setup()
        pg = og.PathGeometric(si, [self._state(xy) for xy in path.waypoints.tolist()])
        with _quiet_ompl():
            og.PathSimplifier(si).simplifyMax(pg)
        self._interpolate(pg)
        out = self._to_path(pg)
        if self.checker.path_ok(out.waypoints) and out.start == path.start and out.end == path.end:
            return Path.from_waypoints(out.waypoints, path.cells)
        return smooth_path(self.grid, path, self.margin_m)


def _roadmap_path(si, data: ob.PlannerData) -> og.PathGeometric | None:
    """Shortest start-goal path in a PRM roadmap (Euclidean edge lengths), deterministic."""
    n = data.numVertices()
    xy = np.array([(data.getVertex(i).getState()[0], data.getVertex(i).getState()[1])
                   for i in range(n)])  # fmt: skip
    rows, cols = [], []
    for i in range(n):
        for j in data.getEdges(i):
            rows.append(i)
            cols.append(j)
    if not rows:
        return None
    rows_a, cols_a = np.array(rows), np.array(cols)
    w = np.hypot(*(xy[rows_a] - xy[cols_a]).T) + 1e-12  # keep zero-length edges as edges
    graph = csr_matrix((w, (rows_a, cols_a)), shape=(n, n))
    s, t = data.getStartIndex(0), data.getGoalIndex(0)
    dist, pred = dijkstra(graph, directed=False, indices=s, return_predecessors=True)
    if not np.isfinite(dist[t]):
        return None
    chain = [t]
    while chain[-1] != s:
        chain.append(int(pred[chain[-1]]))
    states = [data.getVertex(i).getState() for i in reversed(chain)]
    return og.PathGeometric(si, states)
