"""Min-cost matching of the free robots to the waiting tasks (MODEL.md section 11).

At every epoch the robots that are free now (idle ones, the decider among them) are matched
one-to-one to the first ``max_tasks`` waiting tasks by
:func:`scipy.optimize.linear_sum_assignment` on

    cost[r, t] = travel_s(r, t) + service_s(t) - priority_offset_s * (priority(t) - 1)

so a higher priority goes first whenever the offset exceeds the spread of travel plus service
times. Pairs whose battery would not stay feasible (MODEL.md section 5), and for the decider
tasks that are not valid actions, cost ``PROHIBITIVE_S``. The deciding robot takes its matched
task; matched to nothing (more free robots than tasks, or only prohibitive pairs), it waits, or
charges when its battery is below ``robots.auto_charge_frac`` and charging is allowed (with no
valid task at all it does what greedy does: charge if allowed, else wait).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from agents.assignment import StationTables, build_problem, plan_action, station_tables
from agents.params import MatchingParams
from desim.decision import Decision
from desim.scenario import Scenario

__all__ = ["PROHIBITIVE_S", "MatchingPolicy"]

#: Cost (s) of a pair that must not be matched.
PROHIBITIVE_S = 1.0e9


class MatchingPolicy:
    """Min-cost one-to-one matching of free robots to waiting tasks; the decider takes its
    match. Cost = travel time + service time - ``priority_offset_s`` x (priority - 1); battery-
    infeasible pairs (and invalid actions for the decider) are prohibitive.

    Parameters (defaults): ``priority_offset_s`` 1800.0 (s per priority level: larger than any
    travel plus service difference on the built-in yards, so priorities are strict),
    ``max_tasks`` None (= 3 x ``tasks.candidates``).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        priority_offset_s: float = MatchingParams.priority_offset_s,
        max_tasks: int | None = MatchingParams.max_tasks,
    ):
        self.priority_offset_s = priority_offset_s
        self.max_tasks = max_tasks
        self._tables: StationTables | None = None

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        pass  # deterministic

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        self._tables = station_tables(decision.sim.station, self._tables)
        limit = self.max_tasks if self.max_tasks is not None else 3 * decision.n_slots
        p = build_problem(decision, self._tables, limit)
        free = np.flatnonzero(p.idle)
        if p.n_tasks == 0 or free.size == 0:
            return plan_action(decision, p, -1)
        start = p.start_m[free]  # (f, n)
        with np.errstate(invalid="ignore"):
            need = p.reserve_wh + p.inspect_wh + p.move_wh_per_m * (start + p.dock_m)
            ok = p.battery_wh[free][:, None] >= need
        ok &= np.isfinite(start)
        d = int(np.flatnonzero(free == p.decider)[0])
        ok[d] &= p.valid_first
        cost = start / p.speed_mps + p.service_s - self.priority_offset_s * (p.priority - 1)
        cost = np.where(ok, cost, PROHIBITIVE_S)
        rows, cols = linear_sum_assignment(cost)
        match = dict(zip(rows.tolist(), cols.tolist(), strict=True))
        task = match.get(d, -1)
        if task >= 0 and not ok[d, task]:
            task = -1
        return plan_action(decision, p, task)
