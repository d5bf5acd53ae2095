"""Decisions of a bus fleet: the plant's own :class:`~desim.decision.Decision`, built from a
:class:`~desim.sim.Simulation` set to the fleet's state as the master's twin sees it.

The board is a plant with no arrivals and no faults, started at the master's time, whose robot
records and task queue are overwritten with the twin's values (positions, batteries, who is
busy with what, the waiting tasks with their ids and arrival times) and the calibrated
estimates; ``build_decision`` then computes candidates, features and mask exactly as in the
in-process plant, so every registered allocator answers a bus decision as it would answer the
plant's. Busy AGVs appear as robots travelling on their task (path unknown to the board).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from desim.decision import Decision
from desim.records import RobotRecord, Status
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.station import StationMap

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["DecisionBoard"]


class DecisionBoard:
    def __init__(self, scenario: Scenario, seed: int, station: StationMap):
        self.scenario = scenario
        self.seed = seed
        self.station = station

    def plant(self, master: MasterCore, ahead: AgvTwin | None = None) -> Simulation:
        """A plant at the master's time holding the fleet's state (built without starting it:
        no RNG streams, no processes, so one costs little even for a large fleet). ``ahead``:
        an AGV whose inspection ends soon, shown free where it stands with the battery it will
        have then (a decision taken ahead, :mod:`desim.fleet.updates`)."""
        robots = [self._robot(master, agv) for agv in master.agvs]
        if ahead is not None:
            robots[ahead.index] = self._free_soon(master, ahead)
        return Simulation.from_state(
            self.scenario,
            t=master.now,
            robots=robots,
            waiting=master.queue.ordered(),
            known=master.tasks.values(),
            next_task_id=master.next_task_id,
            seed=self.seed,
            station=self.station,
            estimates=master.calibrator.estimates(),
        )

    def _robot(self, master: MasterCore, agv: AgvTwin) -> RobotRecord:
        """The robot record of ``agv`` as the master's twin predicts it now."""
        grid = self.station.grid
        docks = self.station.docks
        if agv.seen and math.isfinite(agv.x):
            x, y = master.predict_xy(agv, master.now)
            battery = master.predict_battery(agv, master.now)
        else:  # not heard of yet: where the plant would start it
            x, y = grid.cell_center_xy(docks[agv.index % len(docks)])
            battery = self.scenario.robots.battery_wh * self.scenario.robots.initial_battery_frac
        cell = grid.cell_at_xy(x, y)
        cx, cy = grid.cell_center_xy(cell)
        if math.hypot(x - cx, y - cy) <= 1e-9:
            x, y = cx, cy
        r = RobotRecord(agv.index, Status.IDLE, x, y, cell, battery, since_t=master.now)
        r.hold_until_t = agv.hold_until_t
        if master.is_free(agv):
            r.status = Status.IDLE
        elif agv.fault or agv.fatal:
            r.status = Status.FAILED
        elif agv.order_kind == "task" and agv.task is not None:
            r.status = Status.TRAVELLING
            r.task = agv.task
        else:
            r.status = Status.TO_DOCK if agv.order_kind == "charge" else Status.FAILED
        return r

    def _free_soon(self, master: MasterCore, agv: AgvTwin) -> RobotRecord:
        """``agv`` as the plant shows a robot that has just finished its inspection: idle at
        its cell, its battery less what the rest of the inspection takes."""
        grid = self.station.grid
        cell = grid.cell_at_xy(agv.x, agv.y)
        x, y = grid.cell_center_xy(cell)
        battery = agv.battery_wh
        task = master.tasks.get(agv.task) if agv.task is not None else None
        if task is not None and task.service_s > 0 and agv.inspect_start_t is not None:
            left = max(task.service_s - (master.now - agv.inspect_start_t), 0.0)
            battery = max(battery - task.inspect_wh * left / task.service_s, 0.0)
        r = RobotRecord(agv.index, Status.IDLE, x, y, cell, battery, since_t=master.now)
        r.hold_until_t = agv.hold_until_t
        return r

    def decision(self, master: MasterCore, agv: AgvTwin, preemptive: bool = False) -> Decision:
        """The allocator's decision for ``agv`` on a plant built from the master's state."""
        sim = self.plant(master)
        return sim.build_decision(sim.robots[agv.index], preemptive=preemptive)
