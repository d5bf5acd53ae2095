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

import logging
import math
from typing import TYPE_CHECKING, Any

from desim.fleet.common import Outgoing
from desim.records import Status, Task, TaskState

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["Dispatch"]

log = logging.getLogger("desim.fleet")


class Dispatch:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: tasks and decisions."""

    def _requeue(self: MasterCore, task: Task) -> None:
        if task.state is TaskState.WAITING or task.id not in self.tasks:
            return  # already waiting (or gone): never twice in the queue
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
            holder = self.agvs[other]
            if holder.task == task.id:
                holder.task = None  # it holds the task no more; its order is cancelled
                self._cancel_pending.append(holder)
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
            alarm_id = data.get("id")
            if alarm_id is not None and not isinstance(alarm_id, str | int):
                raise TypeError
        except (KeyError, TypeError, ValueError, AttributeError):
            return self._reject("bad_alarm")
        if alarm_id is not None:
            key = str(alarm_id)
            if key in self._alarm_ids:  # a redelivered alarm (QoS 1) is not a second task
                self.ignored["duplicate_alarm"] += 1
                return []
            self._alarm_ids.add(key)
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
    def _tick(self: MasterCore, now: float, wall: float | None = None) -> list[Outgoing]:
        """Bring the master to simulated time ``now``: new routine tasks, stale AGVs, late
        tasks, orders to resend, and decisions for free AGVs."""
        self.now = max(self.now, now)
        kinds = self.scenario.tasks.kinds
        for ev in self.schedule.advance(self.now):
            self._schedule_taken += 1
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
        out: list[Outgoing] = [
            self._cancel(a) for a in self._cancel_pending if a.order is not None and not a.cancel_id
        ]
        self._cancel_pending.clear()
        for agv in self.agvs:
            if agv.will_t is not None and self.now >= agv.will_until_t:
                self._expire_will(agv)
            if agv.seen and not agv.fault and self.now - agv.t_state > self.stale_s:
                self._fault(agv, "stale")
            if agv.cancel_id and self.now > agv.cancel_sent_t + self.cancel_timeout_s:
                self.counts["cancels_unanswered"] += 1
                self._cancel_refused(agv, "no answer")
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
        """An order the AGV's states do not show after ``resend_s`` goes again (the same
        order, a new header), at most ``max_resends`` times and within the rate bound; then
        the master gives it up as rejected. An order the AGV rejected never goes again."""
        out = []
        for agv in self.agvs:
            o = agv.order
            if o is None or agv.fault or agv.accepted or agv.cancel_id:
                continue
            if (
                agv.reported_order == o.orderId and agv.reported_update >= o.orderUpdateId
            ) or o.orderId in agv.rejected:
                continue
            if agv.t_state > agv.order_sent_t + self.resend_s:
                if agv.resends >= self.max_resends:
                    why = f"not taken after {agv.resends} resends"
                    if self._update_pending(agv):
                        self._update_rejected(agv, why)
                        continue
                    self.counts["orders_abandoned"] += 1
                    self._order_rejected(agv, why)
                    continue
                if not self._rate_ok(agv):
                    continue
                agv.resends += 1
                self.counts["resent"] += 1
                out.append(self._send_order(agv, o, resend=True))
        return out

    def _rate_ok(self: MasterCore, agv: AgvTwin) -> bool:
        """At most ``max_orders_per_min`` orders (resends included) to one AGV in any minute
        of simulated time."""
        times = agv.order_times
        while times and times[0] <= self.now - 60.0:
            times.pop(0)
        if len(times) < self.max_orders_per_min:
            agv.rate_limited = False
            return True
        if not agv.rate_limited:
            agv.rate_limited = True
            self.counts["rate_limited"] += 1
            log.info("%s: %d orders in the last minute, no more for now", agv.serial, len(times))
        return False

    def is_free(self: MasterCore, agv: AgvTwin) -> bool:
        """Connected (and no CONNECTIONBROKEN pending), reporting from a plausible position, no
        FATAL error, no open order nor pending cancel, not driving nor charging, no action
        running, no work left (nodes or edges, released or not)."""
        return (
            agv.seen
            and not agv.fault
            and agv.will_t is None
            and not agv.fatal
            and agv.position_ok
            and agv.order is None
            and not agv.cancel_id
            and not agv.driving
            and not agv.charging
            and agv.pending_nodes == 0
            and agv.pending_edges == 0
            and agv.running_actions == 0
            and math.isfinite(agv.x)
            and math.isfinite(agv.y)
        )

    def _may_dispatch(self: MasterCore, agv: AgvTwin) -> bool:
        return (
            self.is_free(agv)
            and agv.hold_until_t <= self.now
            and agv.backoff_until_t <= self.now
            and self._rate_ok(agv)
        )

    def holders(self: MasterCore) -> dict[int, list[str]]:
        """The AGVs holding each task (the invariant: at most one): connected AGVs whose
        twin carries the task, and the one the task names."""
        held: dict[int, set[str]] = {}
        for a in self.agvs:
            if a.task is not None and not a.fault:
                held.setdefault(a.task, set()).add(a.serial)
            if a.next_task is not None and not a.fault:  # appended by an order update
                held.setdefault(a.next_task, set()).add(a.serial)
        for t in self.tasks.values():
            if t.robot is not None and not self.agvs[t.robot].fault:
                held.setdefault(t.id, set()).add(self.agvs[t.robot].serial)
        return {k: sorted(v) for k, v in held.items()}

    def _dispatch(self: MasterCore, wall: float | None) -> list[Outgoing]:
        out: list[Outgoing] = []
        sc = self.scenario.robots
        board = None
        while True:
            free = [a for a in self.agvs if self._may_dispatch(a)]
            if not free:
                break
            if not self.queue:
                for a in free:  # the plant's rule: an idle robot low on battery goes to charge
                    if a.battery_wh < sc.auto_charge_frac * sc.battery_wh:
                        out += self._contained(a, self._charge_orders, a, wall)
                    a.free_wall = None  # from here on it waits for work, not for dispatch
                break
            agv = free[0]
            if board is None:  # one plant per tick, kept in step with the answers below
                board = self.board.plant(self)
            sent = self._contained(agv, self._decide, agv, board, wall)
            if sent is None:
                board = None  # the board may be half-updated: a fresh one
            else:
                out += sent
        if self.order_updates:
            out += self._appends(wall)
        out += self._preemptions(wall)
        return out

    def _charge_orders(self: MasterCore, agv: AgvTwin, wall: float | None) -> list[Outgoing]:
        return [self._charge_order(agv, wall)]

    def _contained(self: MasterCore, agv: AgvTwin, step, *args: Any) -> Any:
        """``step(*args)``, or None if it raised: the error is logged with the AGV, counted, and
        the AGV backs off, so that one bad decision never stops the others."""
        try:
            return step(*args)
        except Exception:
            self.counts["dispatch_errors"] += 1
            log.exception("dispatch to %s at (%.2f, %.2f) failed", agv.serial, agv.x, agv.y)
            self._back_off(agv, "dispatch error")
            return None

    def _decide(
        self: MasterCore, agv: AgvTwin, board: Any, wall: float | None, append: bool = False
    ) -> list[Outgoing]:
        """The plant's decision for ``agv`` on ``board``, as an order (with ``append``: as an
        update of its running order, :mod:`desim.fleet.updates`)."""
        out: list[Outgoing] = []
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
            out.append(self._charge_order(agv, wall, append))
            robot.status = Status.TO_DOCK
        else:
            task = self.tasks[decision.candidates[action].task]
            out.append(self._task_order(agv, task, wall, append))
            copy = board.tasks[task.id]
            board.queue.remove(copy)
            copy.state, copy.robot = TaskState.ASSIGNED, agv.index
            robot.status, robot.task = Status.TRAVELLING, task.id
        return out

    def _preemptions(self: MasterCore, wall: float | None) -> list[Outgoing]:
        """An alarm waiting with no AGV free: offer the nearest AGV on a routine task the
        choice (the plant's preemptive decision); if it takes the alarm: cancelOrder, then the
        new order."""
        if not self.scenario.tasks.preempt or any(self._may_dispatch(a) for a in self.agvs):
            return []
        out: list[Outgoing] = []
        for task in [
            t for t in self.queue.ordered() if t.emergent and t.id not in self._preempt_asked
        ]:
            self._preempt_asked.add(task.id)
            busy = [
                a
                for a in self.agvs
                if not a.fault
                and not a.cancel_id
                and a.accepted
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
            sent = self._contained(agv, self._preempt, agv)
            out += sent or []
        return out

    def _preempt(self: MasterCore, agv: AgvTwin) -> list[Outgoing]:
        """The preemptive decision for ``agv``: if it takes an alarm, cancelOrder; the task
        changes hands when the AGV confirms the cancel (:meth:`FleetTwin._cancel_confirmed`)."""
        decision = self.board.decision(self, agv, preemptive=True)
        action = int(self.policy.act(decision))
        self.counts["decisions"] += 1
        if 0 <= action < decision.n_slots and decision.mask[action]:
            chosen = self.tasks[decision.candidates[action].task]
            self.counts["preemptions_asked"] += 1
            log.info("%s: cancel of task %s asked for alarm %s", agv.serial, agv.task, chosen.id)
            return [self._cancel(agv, then=chosen.id)]
        return []
