"""Offered load of a scenario (MODEL.md section 4), computed from its station and rates.

rho = (arrival rate) x (mean service + mean travel + charging share) / M, where
- mean service weights each point by its inspection weight, each of its task kinds equally,
  and mixes routine and emergent tasks by their rates;
- mean travel is the weighted mean exact path length between two task points (a robot comes
  from its previous task) at the nominal speed;
- charging share is the time at a charger that replaces a task's energy (travel energy plus
  processing energy) at the charging power.
Fleet utilization measured in a run (``utilization`` metric) should be close to rho below 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from desim.scenario import Scenario
from desim.station import StationMap

__all__ = ["LoadEstimate", "offered_load"]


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
    cells = [p.cell for p in station.points]
    dist = np.array([[station.distances.distance(a, b) for b in cells] for a in cells])
    mean_m = float(weights @ dist @ weights)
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
