"""Offered load of a scenario (MODEL.md section 4), computed from its station and rates.

rho = (arrival rate) x (mean service + mean travel + charging share) / M, where
- mean service weights each point by its inspection weight, each of its task kinds equally,
  and mixes routine and emergent tasks by their rates;
- mean travel is the weighted mean exact path length between two task points (a robot comes
  from its previous task) at the nominal speed; over all pairs up to ``EXACT_POINTS`` points,
  beyond that (the scale yards) over ``SAMPLED_GOALS`` goal points drawn by weight from a
  fixed seed, so that the estimate needs that many distance fields rather than one a point;
- charging share is the time at a charger that replaces a task's energy (travel energy plus
  processing energy) at the charging power.
Fleet utilization measured in a run (``utilization`` metric) should be close to rho below 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim.scenario import Scenario
from desim.station import StationMap

__all__ = ["EXACT_POINTS", "SAMPLED_GOALS", "LoadEstimate", "offered_load"]

EXACT_POINTS = 256
SAMPLED_GOALS = 32


@dataclass(frozen=True)
class LoadEstimate:
    rho: float
    arrival_per_min: float
    mean_service_s: float
    mean_travel_s: float
    charging_share_s: float


def offered_load(scenario: Scenario, station: StationMap) -> LoadEstimate:
    """The offered load rho of ``scenario`` on ``station``."""
    tasks = scenario.tasks
    robots = scenario.robots
    weights = np.array([p.weight for p in station.points], dtype=float)
    weights /= weights.sum()
    routine_service = sum(
        w * np.mean([tasks.kinds[k].service_s for k in p.task_kinds])
        for w, p in zip(weights, station.points, strict=True)
    )
    routine_wh = sum(
        w * np.mean([tasks.kinds[k].inspect_wh for k in p.task_kinds])
        for w, p in zip(weights, station.points, strict=True)
    )
    mean_m = _mean_travel_m(station, weights)
    chi, chi_e = tasks.routine_rate_per_min, tasks.emergent.rate_per_min
    rate = chi + chi_e
    if rate == 0:
        return LoadEstimate(0.0, 0.0, 0.0, mean_m / robots.speed_mps, 0.0)
    service = (chi * routine_service + chi_e * tasks.emergent.service_s) / rate
    wh = (
        chi * routine_wh + chi_e * tasks.emergent.inspect_wh
    ) / rate + robots.move_wh_per_m * mean_m
    travel = mean_m / robots.speed_mps
    charging = wh / robots.charge_w * 3600.0
    rho = rate / 60.0 * (service + travel + charging) / robots.count
    return LoadEstimate(float(rho), rate, float(service), travel, float(charging))


def _mean_travel_m(station: StationMap, weights: np.ndarray) -> float:
    """Weighted mean path length (m) between two points: exact over all pairs for up to
    ``EXACT_POINTS`` points, else an importance-sampled mean over ``SAMPLED_GOALS`` goals
    drawn with probability ``weights`` (an unbiased estimate; a fixed seed, so repeatable)."""
    cells = [p.cell for p in station.points]
    if len(cells) <= EXACT_POINTS:
        # dist[a, b] = distance(a, b) = the field of b read at a: one call per goal b
        dist = np.array([station.distances.values(b, cells) for b in cells]).T
        return float(weights @ dist @ weights)
    rows = np.array([c.row for c in cells])
    cols = np.array([c.col for c in cells])
    goals = np.random.default_rng(0).choice(len(cells), size=SAMPLED_GOALS, p=weights)
    means = [float(weights @ station.distances.field(cells[g])[rows, cols]) for g in goals]
    return float(np.mean(means))
