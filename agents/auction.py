"""Sequential single-item auction with marginal-cost bids (MODEL.md section 11).

At every epoch the waiting tasks are auctioned one at a time in candidate order (priority
desc, arrival asc). Each robot's plan starts where and when it will be free
(:func:`agents.assignment.robot_starts`: a charging robot is not free "now", its plan starts at
its dock at the end of the charge). A robot bids the marginal predicted cost C (MODEL.md
section 7, as :mod:`agents.assignment` computes it: energy, priority-weighted flow time of the
task and of the tasks it delays) of inserting the task into its plan, among the battery-feasible
insertions. The lowest bid wins (ties: lowest robot id).
"""

from __future__ import annotations

import math

import numpy as np

from agents.assignment import (
    FleetEvaluator,
    FleetProblem,
    StationTables,
    build_problem,
    plan_action,
    station_tables,
)
from agents.params import AuctionParams
from desim.decision import Decision
from desim.scenario import Scenario

__all__ = ["AuctionPolicy"]


class AuctionPolicy:
    """Sequential single-item auction; the decider takes the first task of its plan.

    Tasks are auctioned in candidate order; each robot bids the marginal cost of inserting the
    task into its current plan, and the lowest bid wins. With ``prefer_idle`` a robot whose plan
    is still empty and that is free now wins against any robot with work whenever it can take
    the task (the cheapest such bid wins), so a busy robot does not reserve a task that an idle
    one could start now. The deciding robot takes the first task of its plan; if it won none, it
    waits (or charges when its battery is below ``robots.auto_charge_frac`` and charging is
    allowed). The decider may only begin with a valid action.

    Parameters (defaults): ``prefer_idle`` True; ``insertion`` "best" (cheapest position in the
    plan) or "end" (append only: then "first task of its plan" is the first task it wins, and a
    lone robot serves in candidate order); ``max_tasks`` None (= ``tasks.candidates``: the
    tasks the decider can see).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        prefer_idle: bool = AuctionParams.prefer_idle,
        insertion: str = AuctionParams.insertion,
        max_tasks: int | None = AuctionParams.max_tasks,
    ):
        if insertion not in ("best", "end"):
            raise ValueError(f"insertion: '{insertion}' is not 'best' or 'end'")
        self.prefer_idle = prefer_idle
        self.insertion = insertion
        self.max_tasks = max_tasks
        self._tables: StationTables | None = None

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        pass  # deterministic: ties break by robot id

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        self._tables = station_tables(decision.sim.station, self._tables)
        limit = self.max_tasks if self.max_tasks is not None else decision.n_slots
        problem = build_problem(decision, self._tables, limit)
        routes = self.auction(problem)
        route = routes[problem.decider]
        return plan_action(decision, problem, route[0] if route else -1)

    # ------------------------------------------------------------------ the auction
    def auction(self, problem: FleetProblem) -> list[list[int]]:
        """Every robot's plan (task indices in visiting order) after the auction."""
        evaluator = FleetEvaluator(problem)
        routes: list[list[int]] = [[] for _ in range(problem.n_robots)]
        costs = [0.0] * problem.n_robots
        for task in range(problem.n_tasks):
            bids = []
            for r in range(problem.n_robots):
                bid, route = self._bid(evaluator, r, routes[r], task)
                bids.append((bid - costs[r] if route is not None else math.inf, r, route))
            pool = bids
            if self.prefer_idle:
                idle = [b for b in bids if not routes[b[1]] and problem.idle[b[1]]]
                if any(math.isfinite(b[0]) for b in idle):
                    pool = idle
            bid, r, route = min(pool, key=lambda b: (b[0], b[1]))
            if math.isfinite(bid) and route is not None:
                routes[r] = route
                costs[r] += bid
        return routes

    def _bid(
        self, evaluator: FleetEvaluator, robot: int, route: list[int], task: int
    ) -> tuple[float, list[int] | None]:
        """(cost of the robot's plan with ``task`` inserted at its best feasible position,
        that plan), or (inf, None) if no insertion is feasible."""
        positions = (
            range(len(route), len(route) + 1) if self.insertion == "end" else range(len(route) + 1)
        )
        options = [route[:k] + [task] + route[k:] for k in positions]
        cost = _route_costs(evaluator, robot, options)
        k = int(np.argmin(cost))
        if not math.isfinite(cost[k]):
            return math.inf, None
        return float(cost[k]), options[k]


def _route_costs(evaluator: FleetEvaluator, robot: int, routes: list[list[int]]) -> np.ndarray:
    """Cost of each route (same length) driven by ``robot`` alone; inf if a stop is infeasible."""
    seqs = np.array(routes, dtype=np.intp)
    batch = evaluator.new_batch(len(routes))
    robots = np.full(len(routes), robot, dtype=np.intp)
    feasible = np.ones(len(routes), dtype=bool)
    for j in range(seqs.shape[1]):
        _finish, _travel, ok = evaluator.options(batch, seqs[:, j])
        feasible &= ok[:, robot]
        evaluator.place(batch, seqs[:, j], robots)
    return np.where(feasible, batch.cost, np.inf)
