"""Rolling-horizon vehicle routing with OR-Tools, re-solved at every epoch (MODEL.md 11).

At every epoch the first ``task_factor`` x ``tasks.candidates`` waiting tasks and all robots
(from where and when each will be free, :func:`agents.assignment.robot_starts`) make one
open-route VRP: every vehicle starts at its own start node with its start time fixed to its
free time and ends at a shared dummy node reached at no cost (no return to a dock). The
objective is the predicted cost C of MODEL.md section 7 in integer units:

- arc cost: ``alpha * eta * metres`` (travel energy; processing energy is the same in every
  plan and left out);
- flow time: a soft upper bound 0 on each task's arrival time in the ``time`` dimension
  (transit = service at the origin + travel), coefficient ``beta * phi * w_k`` per minute, so
  the penalty is the priority-weighted flow time (arrival + service + age, the last two
  constant);
- emergent deadlines: a second dimension ``late`` (same transits) with a soft upper bound at
  "deadline - service" and ``deadline_weight`` Wh-equivalent per minute late.

Battery feasibility is the plant's (the action mask); the decider's first stop is restricted
to tasks whose action is valid by removing the other values from its start node's NextVar.

**Search budget.** Path-cheapest-arc first solution, then guided local search stopped by
``solution_limit`` (a count of solutions) or ``branch_limit`` (a count of search branches,
a ``Solver.BranchesLimit`` monitor), whichever comes first: both are counts, not times. The
branch limit is needed: on a small instance (two tasks, one robot) GLS never finds enough
distinct solutions and would search forever. The routing solver is single-threaded and
deterministic: the same model gives the same solution, so the policy's seed is not needed
(it is accepted and ignored). No wall-clock limit is set.
"""

from __future__ import annotations

import numpy as np
from ortools.constraint_solver import pywrapcp, routing_enums_pb2

from agents.assignment import (
    FleetProblem,
    StationTables,
    build_problem,
    greedy_valid,
    idle_fallback,
    plan_action,
    station_tables,
)
from agents.params import RoutingParams
from desim.decision import Decision
from desim.scenario import Scenario

__all__ = ["RoutingPolicy", "solve_routes"]

TIME_UNITS_PER_S = 10  # deciseconds
FLOW_COEF = 100  # integer coefficient of the smallest priority weight, per time unit
UNREACHABLE = 10**7  # transit of an arc that cannot be driven (time units)
HORIZON = 10**9  # capacity of the time dimensions (time units)


def _scaled(problem: FleetProblem, deadline_weight: float):
    """Integer matrices of the model: (transit (N, N), arc cost (N, N), flow coefs (n,),
    lateness bounds (n,) or None, lateness coef)."""
    p = problem
    n, m = p.n_tasks, p.n_robots
    size = n + m + 1
    dist = np.zeros((size, size))
    dist[:n, :n] = p.task_m
    dist[n : n + m, :n] = p.start_m
    reach = np.isfinite(dist)
    travel_units = np.where(reach, dist / p.speed_mps * TIME_UNITS_PER_S, UNREACHABLE)
    transit = np.rint(travel_units).astype(np.int64)
    transit[:n, :] += np.rint(p.service_s * TIME_UNITS_PER_S).astype(np.int64)[:, None]
    transit[:, n + m] = 0  # to the dummy end
    transit[n + m, :] = 0
    transit[:, n : n + m] = 0  # never driven: into a start node
    w_min = float(p.weight.min()) if n else 1.0
    per_unit = p.w_time_per_s / TIME_UNITS_PER_S  # Wh-eq per time unit, weight 1
    unit_wh = per_unit * w_min / FLOW_COEF if per_unit > 0 else 1e-4  # Wh-eq per cost unit
    arc = np.where(reach, p.w_energy * p.move_wh_per_m * dist / unit_wh, UNREACHABLE)
    arc = np.rint(arc).astype(np.int64)
    arc[:, n + m] = 0
    arc[:, n : n + m] = 0
    flow = np.rint(per_unit * p.weight / unit_wh).astype(np.int64)
    late_bound = None
    late_coef = 0
    if np.isfinite(p.deadline_s).any():
        late_coef = int(round(deadline_weight / 60.0 / TIME_UNITS_PER_S / unit_wh))
        slack = np.where(np.isfinite(p.deadline_s), p.deadline_s - p.service_s, HORIZON)
        late_bound = np.rint(np.clip(slack, 0, HORIZON / TIME_UNITS_PER_S) * TIME_UNITS_PER_S)
        late_bound = late_bound.astype(np.int64)
    return transit, arc, flow, late_bound, late_coef


def solve_routes(
    problem: FleetProblem,
    solution_limit: int = 60,
    deadline_weight: float = 100.0,
    branch_limit: int = 5_000,
) -> list[list[int]] | None:
    """Every robot's route (task indices in order) of the best solution found, or None."""
    p = problem
    n, m = p.n_tasks, p.n_robots
    transit, arc, flow, late_bound, late_coef = _scaled(p, deadline_weight)
    manager = pywrapcp.RoutingIndexManager(n + m + 1, m, [n + v for v in range(m)], [n + m] * m)
    routing = pywrapcp.RoutingModel(manager)
    time_cb = routing.RegisterTransitMatrix(transit.tolist())
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(arc.tolist()))
    dims = [("time", flow, np.zeros(n, dtype=np.int64))]
    if late_bound is not None:
        dims.append(("late", np.full(n, late_coef, dtype=np.int64), late_bound))
    free_units = np.rint(p.free_s * TIME_UNITS_PER_S).astype(np.int64)
    for name, coefs, bounds in dims:
        routing.AddDimension(time_cb, 0, HORIZON, False, name)
        dim = routing.GetDimensionOrDie(name)
        for v in range(m):
            dim.CumulVar(routing.Start(v)).SetValue(int(free_units[v]))
        for i in range(n):
            if coefs[i] > 0 and bounds[i] < HORIZON:
                dim.SetCumulVarSoftUpperBound(manager.NodeToIndex(i), int(bounds[i]), int(coefs[i]))
    invalid = [manager.NodeToIndex(i) for i in range(n) if not p.valid_first[i]]
    if invalid:
        routing.NextVar(routing.Start(p.decider)).RemoveValues(invalid)
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.solution_limit = solution_limit
    # GLS may never reach the solution limit on a small instance (few distinct solutions):
    # a limit on search branches, deterministic like it, always ends the search
    routing.AddSearchMonitor(routing.solver().BranchesLimit(branch_limit))
    solution = routing.SolveWithParameters(params)
    if solution is None:
        return None
    routes: list[list[int]] = []
    for v in range(m):
        route, index = [], solution.Value(routing.NextVar(routing.Start(v)))
        while not routing.IsEnd(index):
            route.append(manager.IndexToNode(index))
            index = solution.Value(routing.NextVar(index))
        routes.append(route)
    return routes


class RoutingPolicy:
    """Open-route VRP over all robots re-solved at every epoch; the decider takes its first
    stop (an empty route: it waits, or charges when its battery is below
    ``robots.auto_charge_frac``; no solution: greedy's choice among the valid tasks).

    Parameters (defaults): ``solution_limit`` 60 (solutions of the guided local search),
    ``branch_limit`` 5000 (search branches: ends the search where few distinct solutions
    exist), ``deadline_weight`` 100.0 (Wh-equivalent per minute an alarm is predicted late),
    ``task_factor`` 3 (tasks planned: ``task_factor`` x ``tasks.candidates``).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        solution_limit: int = RoutingParams.solution_limit,
        deadline_weight: float = RoutingParams.deadline_weight,
        task_factor: int = RoutingParams.task_factor,
        branch_limit: int = RoutingParams.branch_limit,
    ):
        self.solution_limit = solution_limit
        self.branch_limit = branch_limit
        self.deadline_weight = deadline_weight
        self.task_factor = task_factor
        self._tables: StationTables | None = None

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        pass  # the solver is deterministic (see the module docstring)

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        self._tables = station_tables(decision.sim.station, self._tables)
        problem = build_problem(decision, self._tables, self.task_factor * decision.n_slots)
        if problem.n_tasks == 0:
            return idle_fallback(decision)
        routes = solve_routes(problem, self.solution_limit, self.deadline_weight, self.branch_limit)
        if routes is None:
            pick = greedy_valid(decision)
            return pick if pick is not None else idle_fallback(decision)
        route = routes[problem.decider]
        return plan_action(decision, problem, route[0] if route else -1)
