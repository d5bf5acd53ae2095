"""Decision epochs: who decides when, what the deciding robot sees, and carrying out the
answer (MODEL.md section 8). A mixin of :class:`desim.sim.Simulation`.

An epoch occurs when a robot needs work (it became idle, finished charging, was repaired) and
Q is not empty, when a task arrives and a robot is idle, and (with ``tasks.preempt``) when an
alarm arrives while no robot is idle: the robot on a routine task nearest to the alarm is then
offered a preemptive decision. Simultaneous epochs are taken in robot-id order.
"""

from __future__ import annotations

import math
from itertools import compress, repeat
from operator import attrgetter, is_
from typing import TYPE_CHECKING

import numpy as np

from desim.decision import Candidate, Decision
from desim.engine import ORDER_ROBOT
from desim.errors import PolicyError, ScenarioError
from desim.records import RobotRecord, Status, Task, TaskState
from desim.scenario import MIN_STEP_S
from desim.trace import Decided
from planning.grid import Cell

if TYPE_CHECKING:
    from desim.sim import Simulation

__all__ = ["Epochs"]

_STATUS = attrgetter("status")
_BATCHED_OTHERS = 8  # other idle robots from which their distances are read in one call


class Epochs:
    """Mixin of :class:`desim.sim.Simulation` holding the decision epochs."""

    maybe_idle: bool  # may a robot be idle? (Simulation.__init__, Activities._become_idle)

    def _idle_robots(self: Simulation) -> list[RobotRecord]:
        robots = self.robots
        # [r for r in robots if r.status is Status.IDLE], in C
        return list(compress(robots, map(is_, repeat(Status.IDLE), map(_STATUS, robots))))

    def _request_preemption(self: Simulation, task: Task) -> None:
        cell = self.station.points[task.point].cell
        field_ = self.station.distances.field(cell)
        busy = [
            r
            for r in self.robots
            if r.status in (Status.TRAVELLING, Status.INSPECTING)
            and r.task is not None
            and not self.tasks[r.task].emergent
        ]
        if busy:
            best = min(busy, key=lambda r: (float(field_[self.position_cell(r)]), r.id))
            self.preempt_requests.append((best.id, task.id))

    def _next_decision(self: Simulation) -> Decision | None:
        while self.preempt_requests:
            rid, tid = self.preempt_requests.pop(0)
            r = self.robots[rid]
            task = self.tasks.get(tid)
            if (
                task is not None
                and task.state is TaskState.WAITING
                and r.status in (Status.TRAVELLING, Status.INSPECTING)
                and r.task is not None
                and not self.tasks[r.task].emergent
            ):
                return self.build_decision(r, preemptive=True)
        if not self.queue.count or not self.maybe_idle:
            return None
        idle = Status.IDLE
        if idle not in map(_STATUS, self.robots):  # scanned in C, until a robot becomes idle
            self.maybe_idle = False
            return None
        statuses = list(map(_STATUS, self.robots))
        now = self.env.now
        i = statuses.index(idle)
        while True:  # the idle robots in id order, each found by list.index
            r = self.robots[i]
            if r.hold_until_t <= now:
                return self.build_decision(r)
            try:
                i = statuses.index(idle, i + 1)
            except ValueError:
                return None

    def build_decision(self: Simulation, r: RobotRecord, preemptive: bool = False) -> Decision:
        """The decision robot ``r`` faces now (candidates, features and mask)."""
        sc = self.scenario
        n = sc.tasks.candidates
        now = self.env.now
        est = self.estimates
        move_wh_per_m, speed_mps = est.move_wh_per_m, est.speed_mps
        cap = sc.robots.battery_wh
        reserve = sc.robots.reserve_frac * cap
        battery = self.battery_now(r)
        points = self.station.points
        dock_distance = self.station.dock_distance
        distance_to = self.distance_to
        distances = self.station.distances
        value, values = distances.value, distances.values
        others = [o for o in self._idle_robots() if o.id != r.id]

        # a robot that is not between two cells starts from its cell whatever the goal
        # (Activities._anchor): its anchor is read once, and a distance is then extra + the
        # field's value, the same float as distance_to; with many other idle robots, all
        # anchored, their distances to a task come in one values() call
        def reach(o: RobotRecord, anchor: tuple[Cell, float] | None, cell: Cell) -> float:
            # distance_to(o, cell), from o's anchor where it was read beforehand
            return distance_to(o, cell) if anchor is None else anchor[1] + value(cell, anchor[0])

        own = self._anchor(r, r.cell) if r.next_cell is None else None
        anchors = [self._anchor(o, o.cell) if o.next_cell is None else None for o in others]
        fixed_cells: list[Cell] | None = None
        if len(others) >= _BATCHED_OTHERS and None not in anchors:
            fixed_cells = [a[0] for a in anchors if a is not None]
            fixed_extra = [a[1] for a in anchors if a is not None]
        cands: list[Candidate] = []
        mask = [False] * (n + 2)
        for i, task in enumerate(self.queue.first(n)):
            cell = points[task.point].cell
            dist = reach(r, own, cell)
            dock_m = dock_distance(cell)[0]
            service = est.service_s(task)
            need = move_wh_per_m * (dist + dock_m) + task.inspect_wh
            margin = battery - need - reserve
            travel = dist / speed_mps
            deadline = task.deadline_t
            slack = (deadline - now - travel - service) if deadline is not None else math.inf
            if not others:
                other = math.inf
            elif fixed_cells is not None:
                got = values(cell, fixed_cells)
                other = min([extra + v for extra, v in zip(fixed_extra, got, strict=True)])
            else:
                other = min([reach(o, a, cell) for o, a in zip(others, anchors, strict=True)])
            ok = math.isfinite(dist) and margin >= 0 and (task.emergent or not preemptive)
            cands.append(
                Candidate(
                    task.id,
                    task.point,
                    task.priority,
                    task.emergent,
                    now - task.arrival_t,
                    service,
                    dist,
                    travel,
                    margin,
                    other,
                    slack,
                    ok,
                )
            )
            mask[i] = ok
        mask[n] = (not preemptive) and battery < cap * 0.99
        mask[n + 1] = True
        return Decision(
            now, r.id, tuple(cands), np.array(mask, dtype=bool), preemptive, n, self.view
        )

    def answer(self: Simulation, decision: Decision, action: int) -> None:
        """Carry out ``action`` for the robot of ``decision`` (raises PolicyError if masked)."""
        if decision.t != self.env.now:
            raise PolicyError(f"decision of t={decision.t} answered at t={self.env.now}")
        action = int(action)
        if not (0 <= action < decision.n_actions) or not decision.mask[action]:
            raise PolicyError(
                f"action {action} is masked for robot {decision.robot} at t={decision.t}"
            )
        r = self.robots[decision.robot]
        self.decisions += 1
        self.recorder.emit(
            Decided(
                self.env.now,
                r.id,
                action,
                int(np.count_nonzero(decision.mask)),
                decision.preemptive,
            )
        )
        if action == decision.wait_action:
            if not decision.preemptive:
                r.hold_until_t = self.env.now + self.scenario.tasks.wait_s
                if not r.hold_until_t >= self.env.now + MIN_STEP_S * 0.5:
                    # a 'wait' that does not move the clock would be asked again at once
                    raise ScenarioError(
                        f"tasks.wait_s: {self.scenario.tasks.wait_s:g} s does not let the clock "
                        f"advance at t={self.env.now:g} (at least {MIN_STEP_S:g} s)"
                    )
                self._hold_timer(r)
            return
        if action == decision.charge_action:
            self._leave_idle(r)
            self._go_charge(r)
        else:
            task = self.tasks[decision.candidates[action].task]
            if decision.preemptive:
                self._preempt(r, task)
            else:
                self._leave_idle(r)
                self._assign(r, task)
        self._kick(r)

    def _hold_timer(self: Simulation, r: RobotRecord) -> None:
        """An event at the end of a 'wait': it only makes the decision check run then."""
        self.env.at(r.hold_until_t, ORDER_ROBOT + r.id)
