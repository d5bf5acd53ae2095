"""Spatial teacher rules: nearest with a look-ahead in space and fleet coordination.

:class:`SpatialRule` generalises the generalist's teacher (:class:`agents.generalist.ClusterTeacher`,
``beta`` 0.3 and one neighbour, which it reproduces exactly): among the valid tasks (alarms
first) the one of least ``distance + beta x (the distances from it to its neighbours nearest
other candidates)``, and, with ``coord``, the fleet's other robots taken into account: a robot
that is idle, or will soon be free (its estimated time to be free, :meth:`PlantView.robot_free_at`,
plus its travel from where it will be free), may reach a task sooner than the decider. Its
parameters are :class:`agents.params.SpatialRuleParams` (``--policy-set``). Deterministic (no
random stream), O(M x candidates) per decision, no torch. Screened as teachers on tuning seeds
by ``tools/teacher_screen.py`` (docs/results/teacher.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from agents.params import SpatialRuleParams
from desim.decision import Decision
from desim.policy import task_or_idle
from desim.records import Status
from desim.scenario import Scenario

if TYPE_CHECKING:
    from agents.assignment import StationTables

__all__ = ["SpatialRule", "neighbour_sums"]

_D = SpatialRuleParams()  # the defaults


def neighbour_sums(point_m: np.ndarray, points: np.ndarray, k: int) -> np.ndarray:
    """Per candidate, the sum of the distances from its point to its ``k`` nearest other
    candidates' points (an unreachable one counts 0, as ClusterTeacher; one candidate: 0)."""
    if len(points) < 2:
        return np.zeros(len(points))
    between = point_m[np.ix_(points, points)].copy()
    np.fill_diagonal(between, np.inf)
    if k == 1:
        near = between.min(axis=1)
        return np.where(np.isfinite(near), near, 0.0)
    part = np.sort(between, axis=1)[:, :k]
    return np.where(np.isfinite(part), part, 0.0).sum(axis=1)


class SpatialRule:
    """Nearest with a one-step look-ahead in space (``beta``, ``neighbours``) and optional
    coordination with the other robots (``coord``, ``slack_s``, ``busy``), alarms by rank
    (``alarm_rank``) and a charge threshold (``charge_frac``): see
    :class:`agents.params.SpatialRuleParams`. With no valid task: charge if allowed, else
    wait (nearest's rule)."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        beta: float = _D.beta,
        neighbours: int = _D.neighbours,
        coord: str = _D.coord,
        slack_s: float = _D.slack_s,
        busy: bool = _D.busy,
        alarm_rank: int = _D.alarm_rank,
        charge_frac: float = _D.charge_frac,
        dock_free: bool = _D.dock_free,
    ):
        self.params = SpatialRuleParams(
            beta, neighbours, coord, slack_s, busy, alarm_rank, charge_frac, dock_free
        )
        self._tables: StationTables | None = None

    def reset(self, seed: int) -> None:
        """Nothing to reset: the rule has no state but a cache of the station's tables."""
        pass

    # ------------------------------------------------------------------ the fleet
    def _others_eta(self, decision: Decision) -> np.ndarray:
        """(others, candidates): each other robot's estimated seconds to reach each candidate
        (its time to be free plus its travel from where it will be free)."""
        sim = decision.sim
        p = self.params
        speed = sim.estimates.speed_mps
        value = sim.station.distances.value
        cells = [sim.station.points[c.point].cell for c in decision.candidates]
        rows = []
        for o in sim.robots:
            if o.id == decision.robot or o.status is Status.FAILED:
                continue
            if not p.busy and o.status is not Status.IDLE:
                continue
            free = sim.robot_free_at(o)
            rows.append([free.in_s + value(cell, free.cell) / speed for cell in cells])
        if not rows:
            return np.full((0, len(cells)), np.inf)
        return np.asarray(rows, dtype=float)

    def _matched(self, decision: Decision, valid: list[int], cost_s: np.ndarray, eta: np.ndarray):
        """The decider's task in a greedy matching by arrival time (alarms first), or None."""
        cands = decision.candidates
        n = len(cands)
        own = np.full(n, np.inf)
        own[valid] = cost_s[valid]
        table = np.vstack([own[None, :], eta + cost_s[None, :] - _travel(cands)[None, :]])
        table[1:] += self.params.slack_s
        urgent = np.array([c.emergent for c in cands])
        order = sorted(
            ((not urgent[j], table[r, j], r, j) for r in range(len(table)) for j in range(n)),
        )
        robots_done: set[int] = set()
        tasks_done: set[int] = set()
        for _, t, r, j in order:
            if not np.isfinite(t):
                break
            if r in robots_done or j in tasks_done:
                continue
            if r == 0:
                return j
            robots_done.add(r)
            tasks_done.add(j)
        return None

    # ------------------------------------------------------------------ the decision
    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        from agents.assignment import station_tables

        p = self.params
        cands = decision.candidates
        mask = decision.mask
        valid = [i for i in range(len(cands)) if mask[i]]
        if not valid:
            return task_or_idle(decision, None)
        sim = decision.sim
        if (
            p.charge_frac > 0
            and not decision.preemptive
            and mask[decision.charge_action]
            and not any(cands[i].emergent for i in valid)
        ):
            robot = sim.robots[decision.robot]
            low = sim.battery_now(robot) < p.charge_frac * sim.scenario.robots.battery_wh
            if low and (not p.dock_free or _at_docks(sim) < len(sim.station.docks)):
                return decision.charge_action
        self._tables = station_tables(sim.station, self._tables)
        points = np.array([c.point for c in cands], dtype=np.intp)
        near = neighbour_sums(self._tables.point_m, points, p.neighbours)
        cost_m = np.array([c.distance_m for c in cands]) + p.beta * near
        need_fleet = p.coord != "off" or p.alarm_rank > 0
        eta = self._others_eta(decision) if need_fleet else None
        first = [bool(c.emergent) for c in cands]
        if p.alarm_rank > 0 and eta is not None:
            travel = _travel(cands)
            sooner = (eta < travel[None, :]).sum(axis=0)
            first = [
                bool(c.emergent) and int(sooner[i]) < p.alarm_rank for i, c in enumerate(cands)
            ]
            if decision.preemptive and not any(first[i] for i in valid):
                return decision.wait_action  # carry on: a nearer robot is there sooner
        pool = valid
        if p.coord == "skip" and eta is not None and len(eta):
            travel = _travel(cands)
            taken = eta.min(axis=0) + p.slack_s < travel
            pool = [i for i in valid if not taken[i]] or valid
        elif p.coord == "match" and eta is not None and len(eta):
            speed = sim.estimates.speed_mps
            cost_s = cost_m / speed
            got = self._matched(decision, valid, cost_s, eta)
            if got is not None:
                return int(got)
        return min(pool, key=lambda i: (-int(first[i]), float(cost_m[i]), i))


def _at_docks(sim) -> int:
    """Robots charging or on their way to a dock."""
    return sum(1 for r in sim.robots if r.status in (Status.CHARGING, Status.TO_DOCK))


def _travel(cands) -> np.ndarray:
    return np.array([c.travel_s for c in cands], dtype=float)
