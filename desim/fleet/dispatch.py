"""Dispatch: the master's tasks, its clock and its decisions.

A mixin of :class:`desim.fleet.master.MasterCore`. Tasks come from the scenario's schedule
(routine) and the alarm topic (emergent) into the plant's multi-level queue; a task goes back
to the queue when its AGV faults, fails it or rejects its order, and is completed by the
FINISHED ``inspect`` action that names it. :meth:`~Dispatch.tick` brings the master to a
simulated instant: new routine tasks, stale AGVs, late tasks dropped, orders resent, and, at a
decision epoch (an AGV free and tasks waiting, as in the plant), the plant's own
:class:`~desim.decision.Decision` (:mod:`desim.fleet.decide`) asked of the policy and its
answer turned into an order (:mod:`desim.fleet.orders`); an alarm with no AGV free may preempt
a routine task.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from desim.fleet.common import Outgoing
from desim.records import Status, Task, TaskState

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["Dispatch"]


class Dispatch:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: tasks and decisions."""

    def _requeue(self: MasterCore, task: Task) -> None:
        task.state = TaskState.WAITING
        task.robot = None
        self.queue.push(task)
        self.counts["requeued"] += 1
        for a in self.agvs:
            a.hold_until_t = min(a.hold_until_t, self.now)

    def _complete(self: MasterCore, task: Task, agv: AgvTwin) -> None:
        if task.state is TaskState.WAITING:
            self.queue.remove(task)
        other = task.robot
        task.state = TaskState.DONE
        del self.tasks[task.id]
        self.completed.append(task.id)
        if other is not None and other != agv.index:
            # finished by an AGV that had lost it (fault) while another took it over
            self.counts["completed_by_recovered"] += 1
            self._cancel_pending.append(self.agvs[other])
        if agv.task == task.id:
            agv.task = None

    # ------------------------------------------------------------------ alarms
    def _on_alarm(self: MasterCore, data: Any) -> list[Outgoing]:
        spec = self.scenario.tasks.emergent
        try:
            point = data["point"]
            if not isinstance(point, int) or isinstance(point, bool):
                raise TypeError
            if not 0 <= point < len(self.station.points):
                raise ValueError
            deadline = data.get("deadline_s", spec.deadline_s)
            if deadline is not None and (
                not isinstance(deadline, int | float) or not 0 < deadline < 1e9
            ):
                raise ValueError
        except (KeyError, TypeError, ValueError, AttributeError):
            return self._reject("bad_alarm")
        self.counts["alarms"] += 1
        self._add_task(
            point,
            "alarm",
            self.scenario.tasks.levels,
            spec.service_s,
            spec.inspect_wh,
            None if deadline is None else self.now + float(deadline),
            True,
        )
        return []

    def _add_task(
        self: MasterCore, point, kind, priority, service_s, inspect_wh, deadline_t, emergent
    ) -> Task:
        task = Task(
            self.next_task_id,
            point,
            kind,
            priority,
            self.now,
            service_s,
            inspect_wh,
            deadline_t,
            emergent,
            service_s,
        )
        self.next_task_id += 1
        self.tasks[task.id] = task
        self.queue.push(task)
        self.counts["generated"] += 1
        for a in self.agvs:  # a new task ends every "wait"
            a.hold_until_t = min(a.hold_until_t, self.now)
        return task

    # ------------------------------------------------------------------ time
    def tick(self: MasterCore, now: float, wall: float | None = None) -> list[Outgoing]:
        """Bring the master to simulated time ``now``: new routine tasks, stale AGVs, late
        tasks, orders to resend, and decisions for free AGVs."""
        self.now = max(self.now, now)
        kinds = self.scenario.tasks.kinds
        for ev in self.schedule.advance(self.now):
            spec = kinds[ev.task_kind]
            self._add_task(
                ev.point,
                ev.task_kind,
                ev.priority,
                ev.service_s,
                spec.inspect_wh,
                ev.deadline_t,
                False,
            )
        out: list[Outgoing] = [self._cancel(a) for a in self._cancel_pending]
        self._cancel_pending.clear()
        for agv in self.agvs:
            if agv.seen and not agv.fault and self.now - agv.t_state > self.stale_s:
                self._fault(agv, "stale")
        self._drop_late()
        out += self._resend()
        out += self._dispatch(wall)
        return out

    def _drop_late(self: MasterCore) -> None:
        if not self.scenario.tasks.drop_late:
            return
        for task in list(self.queue.ordered()):
            if task.deadline_t is not None and task.deadline_t < self.now:
                self.queue.remove(task)
                task.state = TaskState.DROPPED
                del self.tasks[task.id]
                self.dropped.append(task.id)

    def _resend(self: MasterCore) -> list[Outgoing]:
        out = []
        for agv in self.agvs:
            o = agv.order
            if o is None or agv.fault or agv.reported_order == o.orderId:
                continue
            if agv.t_state > agv.order_sent_t + self.resend_s:
                self.counts["resent"] += 1
                out.append(self._send_order(agv, o, resend=True))
        return out

    def is_free(self: MasterCore, agv: AgvTwin) -> bool:
        """Connected, reporting, no FATAL error, no open order, not driving nor charging."""
        return (
            agv.seen
            and not agv.fault
            and not agv.fatal
            and agv.order is None
            and not agv.driving
            and not agv.charging
            and agv.pending_nodes == 0
        )

    def _dispatch(self: MasterCore, wall: float | None) -> list[Outgoing]:
        out: list[Outgoing] = []
        sc = self.scenario.robots
        board = None
        while True:
            free = [a for a in self.agvs if self.is_free(a) and a.hold_until_t <= self.now]
            if not free:
                break
            if not self.queue:
                for a in free:  # the plant's rule: an idle robot low on battery goes to charge
                    if a.battery_wh < sc.auto_charge_frac * sc.battery_wh:
                        out.append(self._charge_order(a, wall))
                    a.free_wall = None  # from here on it waits for work, not for dispatch
                break
            agv = free[0]
            if board is None:  # one plant per tick, kept in step with the answers below
                board = self.board.plant(self)
            robot = board.robots[agv.index]
            decision = board.build_decision(robot)
            action = int(self.policy.act(decision))
            self.counts["decisions"] += 1
            if not decision.mask[action] if 0 <= action < decision.n_actions else True:
                self.counts["policy_masked"] += 1
                action = decision.wait_action
            if action == decision.wait_action:
                agv.hold_until_t = self.now + self.scenario.tasks.wait_s
                agv.free_wall = None  # the allocator chose to wait: not a dispatch delay
                self.counts["waits"] += 1
                robot.hold_until_t = agv.hold_until_t
            elif action == decision.charge_action:
                out.append(self._charge_order(agv, wall))
                robot.status = Status.TO_DOCK
            else:
                task = self.tasks[decision.candidates[action].task]
                out.append(self._task_order(agv, task, wall))
                copy = board.tasks[task.id]
                board.queue.remove(copy)
                copy.state, copy.robot = TaskState.ASSIGNED, agv.index
                robot.status, robot.task = Status.TRAVELLING, task.id
        out += self._preemptions(wall)
        return out

    def _preemptions(self: MasterCore, wall: float | None) -> list[Outgoing]:
        """An alarm waiting with no AGV free: offer the nearest AGV on a routine task the
        choice (the plant's preemptive decision); if it takes the alarm: cancelOrder, then the
        new order."""
        if not self.scenario.tasks.preempt or any(self.is_free(a) for a in self.agvs):
            return []
        out = []
        for task in [
            t for t in self.queue.ordered() if t.emergent and t.id not in self._preempt_asked
        ]:
            self._preempt_asked.add(task.id)
            busy = [
                a
                for a in self.agvs
                if not a.fault
                and a.order_kind == "task"
                and a.task is not None
                and a.task in self.tasks
                and not self.tasks[a.task].emergent
            ]
            if not busy:
                continue
            cell = self.station.points[task.point].cell
            field_ = self.station.distances.field(cell)
            agv = min(
                busy, key=lambda a: (float(field_[self.station.grid.cell_at_xy(a.x, a.y)]), a.index)
            )
            decision = self.board.decision(self, agv, preemptive=True)
            action = int(self.policy.act(decision))
            self.counts["decisions"] += 1
            if 0 <= action < decision.n_slots and decision.mask[action]:
                chosen = self.tasks[decision.candidates[action].task]
                assert agv.task is not None  # a busy AGV: the one preempted
                old = self.tasks[agv.task]
                out.append(self._cancel(agv))
                self._requeue(old)
                self.counts["preempted"] += 1
                agv.x, agv.y = self.predict_xy(agv, self.now)
                out.append(self._task_order(agv, chosen, wall))
        return out
