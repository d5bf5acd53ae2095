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
from desim.records import Status, Task
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.station import StationMap
from desim.trace import Recorder

if TYPE_CHECKING:
    from desim.fleet.master import AgvTwin, MasterCore

__all__ = ["DecisionBoard"]


class DecisionBoard:
    def __init__(self, scenario: Scenario, seed: int, station: StationMap):
        self.scenario = scenario
        self.seed = seed
        self.station = station

    def plant(self, master: MasterCore) -> Simulation:
        """A plant at the master's time holding the fleet's state."""
        sim = Simulation(
            self.scenario,
            self.seed,
            physical=False,
            recorder=Recorder(keep=False, digest=False),
            station=self.station,
            estimates=master.calibrator.estimates(),
            t0=master.now,
            arrivals=False,
            faults=False,
        )
        grid = self.station.grid
        for agv, r in zip(master.agvs, sim.robots, strict=True):
            if agv.seen and math.isfinite(agv.x):
                r.x, r.y = master.predict_xy(agv, master.now)
                r.cell = grid.cell_at_xy(r.x, r.y)
                cx, cy = grid.cell_center_xy(r.cell)
                r.x, r.y = (r.x, r.y) if math.hypot(r.x - cx, r.y - cy) > 1e-9 else (cx, cy)
                r.battery_wh = master.predict_battery(agv, master.now)
            r.since_t = master.now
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
        for task in master.queue.ordered():
            sim.queue.push(_copy(task))
        for task in master.tasks.values():
            sim.tasks[task.id] = _copy(task) if task.id not in sim.tasks else sim.tasks[task.id]
        for task in sim.queue.ordered():
            sim.tasks[task.id] = task
        sim.next_task_id = master.next_task_id
        return sim

    def decision(self, master: MasterCore, agv: AgvTwin, preemptive: bool = False) -> Decision:
        sim = self.plant(master)
        return sim.build_decision(sim.robots[agv.index], preemptive=preemptive)


def _copy(task: Task) -> Task:
    return Task(
        task.id,
        task.point,
        task.kind,
        task.priority,
        task.arrival_t,
        task.service_s,
        task.inspect_wh,
        task.deadline_t,
        task.emergent,
        task.remaining_s,
        task.state,
        task.robot,
        task.start_t,
    )
