"""The fleet's twin in the master: one :class:`AgvTwin` per AGV, kept by its reports.

A mixin of :class:`desim.fleet.master.MasterCore`. A checked state (:mod:`desim.fleet.checks`)
updates the AGV's twin: position, battery, what it runs; action states complete or fail the
tasks they name; order errors the AGV reports reject the order; a FATAL error, a broken
connection or a stale state fault the AGV (its task goes back to the queue) and a fresh state
recovers it. Between reports the twin predicts the AGV's position along its order's path at the
calibrated speed (the error of that prediction at each report is the twin's tracking error);
legs and inspections feed the :class:`desim.twin.Calibrator`.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from desim.fleet.common import MANUFACTURER, Outgoing
from desim.fleet.messages import Connection, Order, State, parse_timestamp
from desim.records import TaskState
from desim.trace import InspectStart, LegEnd, LegStart, TaskArrived
from planning import Path

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore

__all__ = ["ORDER_ERRORS", "AgvTwin", "FleetTwin", "order_error"]

log = logging.getLogger("desim.fleet")

#: the error types an AGV reports against an order (VDA 5050 2.0 section 6.10.6 and what
#: implementations send, e.g. vda-5050-lib's noRouteError)
ORDER_ERRORS = frozenset(
    {"orderError", "orderUpdateError", "noRouteError", "orderNoRouteError", "validationError"}
)


def _references(e: Any) -> dict[str, Any]:
    refs: dict[str, Any] = {}
    for r in e.errorReferences or ():
        if isinstance(r, dict) and isinstance(r.get("referenceKey"), str):
            refs[r["referenceKey"]] = r.get("referenceValue")
    return refs


def _error_key(e: Any) -> tuple[str, str, str, str]:
    return (
        e.errorType,
        e.errorLevel,
        e.errorDescription or "",
        json.dumps(e.errorReferences, sort_keys=True, default=str),
    )


def order_error(error_type: str, refs: dict[str, Any]) -> bool:
    """Whether an error is about an order: a known type, any type naming an order or a
    route, or one whose references name an order."""
    low = error_type.lower()
    return (
        error_type in ORDER_ERRORS
        or "order" in low
        or "route" in low
        or refs.get("topic") == "order"
        or "orderId" in refs
        or "orderUpdateId" in refs
    )


@dataclass
class AgvTwin:
    """The master's twin of one AGV (times in simulated s, battery Wh, lengths m)."""

    serial: str
    index: int
    x: float = math.nan
    y: float = math.nan
    theta: float = 0.0
    battery_wh: float = math.nan
    charging: bool = False
    driving: bool = False
    seen: bool = False
    t_state: float = -math.inf
    fault: str = ""
    fatal: bool = False
    reported_order: str = ""
    pending_nodes: int = 0
    action_status: dict[str, str] = field(default_factory=dict)
    # what the master asked of it
    order: Order | None = None
    order_kind: str = ""  # "task" | "charge" | ""
    task: int | None = None
    dock: int | None = None
    order_sent_t: float = -math.inf
    path: Path | None = None
    path_s: float = 0.0
    path_xy: list | None = None  # the path's corners as floats (cache of _project)
    path_cum: list = field(default_factory=list)
    path_xy_of: Path | None = None
    hold_until_t: float = -math.inf
    # calibration bookkeeping
    leg_start_t: float | None = None
    leg_battery_wh: float = math.nan
    inspect_start_t: float | None = None
    free_wall: float | None = None  # when its state first showed it free (dispatch latency)
    # dependability: what keeps the master from dispatching to an AGV that cannot take work
    position_ok: bool = True  # False from a refused position until a plausible one
    running_actions: int = 0  # actions RUNNING, INITIALIZING or PAUSED in its last state
    pending_edges: int = 0
    error_keys: frozenset = frozenset()  # its last state's errors (what is new in the next)
    rejected: set[str] = field(default_factory=set)  # orderIds it rejected: never sent again
    accepted: bool = False  # its state has shown the current order
    resends: int = 0  # of the current order
    backoff_s: float = 0.0  # the last back-off (grows after each rejection or fault, capped)
    backoff_until_t: float = -math.inf
    order_times: list[float] = field(default_factory=list)  # orders sent, last minute (sim s)
    rate_limited: bool = False
    cancel_id: str = ""  # the cancelOrder sent and not yet confirmed nor refused
    cancel_order: str = ""  # the orderId it cancels
    cancel_sent_t: float = -math.inf
    preempt_for: int | None = None  # the alarm it takes once the cancel is confirmed
    readopt: bool = False  # restored from the store: its next state re-adopts it
    # order updates (desim.fleet.updates): the orderUpdateId its last state showed, the order
    # an update extends (until the AGV shows the update), the work it appends (until the
    # running inspection ends), and whether a fault dropped that work
    reported_update: int = 0
    # what its factsheet says (desim.fleet.factsheet): None where it publishes none
    speed_mps: float | None = None
    battery_cap_wh: float | None = None
    t_pos: float = -math.inf  # when its position was reported (a state or a visualization)
    prev_order: Order | None = None
    next_kind: str = ""  # "task" | "charge" | "": nothing appended
    next_task: int | None = None
    next_dock: int | None = None
    next_path: Path | None = None
    dropped_update: bool = False
    # identity (issue 28): who it is on the bus, and what the master believes of its messages
    manufacturer: str = MANUFACTURER
    vacant: bool = False  # a --discover slot that no AGV has taken yet
    will_t: float | None = None  # a CONNECTIONBROKEN not yet believed (when it came, sim s)
    will_until_t: float = math.inf  # when it is believed if nothing contradicts it
    will_states: int = 0  # fresh states since that CONNECTIONBROKEN (without an ONLINE)
    gap_s: float = 0.0  # the longest recent time between its states (decays, sim s)
    instant_sent: set[str] = field(default_factory=set)  # instant actionIds sent to it
    refused_actions: dict[str, tuple[str, str]] = field(default_factory=dict)  # (status, why)
    factsheet: dict | None = None  # its factsheet as published (--discover reads it)

    @property
    def key(self) -> tuple[str, str]:
        """Its identity on the bus: (manufacturer, serialNumber)."""
        return (self.manufacturer, self.serial)


class FleetTwin:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: the twin of each AGV."""

    def _on_connection(self: MasterCore, agv: AgvTwin, msg: Connection) -> list[Outgoing]:
        if msg.connectionState == "ONLINE":
            self.counts["online"] += 1
            # a restarted AGV counts its headerIds from 0 again
            self._last_header.pop((agv.serial, "state"), None)
            if agv.will_t is not None:
                # back after a CONNECTIONBROKEN: its connection did break (and it may have
                # restarted), whatever states came between
                self._believe_will(agv)
            return []
        if msg.connectionState == "CONNECTIONBROKEN":
            self.counts["connection_broken"] += 1
            self._suspect_will(agv)
            return []
        self.counts["offline"] += 1
        self._fault(agv, "offline")
        return []

    # ------------------------------------------------------------------ last wills
    def _suspect_will(self: MasterCore, agv: AgvTwin) -> None:
        """A CONNECTIONBROKEN (the AGV's last will, or a forgery of it) stops dispatch to the
        AGV at once but faults it (its task back to the queue) only once believed: when the
        AGV says ONLINE again (it reconnected: the break was real), or when no fresh state
        of it arrives within the grace (:meth:`_will_grace`). Fresh states within the grace
        and no ONLINE contradict it: a live AGV sent no will, so it is refused
        (``forged_will``) and the AGV carries on. (The broker's ACL is the real defence: a
        forger that also stops the AGV's states, or forges its ONLINE, is believed.)"""
        if agv.fault or agv.will_t is not None:
            return
        agv.will_t = self.now
        agv.will_until_t = self.now + self._will_grace(agv)
        agv.will_states = 0

    def _will_grace(self: MasterCore, agv: AgvTwin) -> float:
        """How long a CONNECTIONBROKEN waits for a contradiction (simulated s): three of the
        AGV's longest recent gaps between states, at least half a wall second (the bus's
        latency at the clock's speed) and a simulated second, at most the stale window."""
        return min(self.stale_s, max(3.0 * agv.gap_s, 0.5 * self.clock.speed, 1.0))

    def _believe_will(self: MasterCore, agv: AgvTwin) -> None:
        agv.will_t, agv.will_until_t = None, math.inf
        self._fault(agv, "connectionbroken")

    def _expire_will(self: MasterCore, agv: AgvTwin) -> None:
        """At the end of the grace: believed if the AGV was silent, refused if it was not."""
        if agv.will_states == 0:
            self._believe_will(agv)
            return
        agv.will_t, agv.will_until_t = None, math.inf
        self._refuse(
            "forged_will",
            agv.serial,
            f"CONNECTIONBROKEN, but {agv.will_states} fresh states and no ONLINE followed",
        )

    def _fault(self: MasterCore, agv: AgvTwin, cause: str) -> None:
        if agv.fault:
            return
        agv.fault = cause
        self.counts["faults"] += 1
        self.counts[f"fault_{cause}"] += 1
        log.info("%s: fault %s (task %s back to the queue)", agv.serial, cause, agv.task)
        if agv.task is not None:
            task = self.tasks.get(agv.task)
            if task is not None and task.state is not TaskState.DONE:
                self._requeue(task)
        if agv.next_kind:  # the work an order update appended goes back too
            self._drop_next(agv)
            agv.dropped_update = True
        agv.driving = False

    # ------------------------------------------------------------------ state
    def _on_state(self: MasterCore, agv: AgvTwin, msg: State, wall: float | None) -> list[Outgoing]:
        t = self.clock.at(parse_timestamp(msg.timestamp))
        self.counts["states"] += 1
        if agv.seen and t > agv.t_state:
            agv.gap_s = max(t - agv.t_state, 0.95 * agv.gap_s)
        if agv.will_t is not None:
            agv.will_states += 1
        if msg.agvPosition is not None:
            if agv.seen and not agv.fault:
                px, py = self.predict_xy(agv, t)
                err = math.hypot(px - msg.agvPosition.x, py - msg.agvPosition.y)
                self.position_errors.append(err)
                if agv.driving or msg.driving:
                    self.position_errors_moving.append(err)
            agv.x, agv.y, agv.theta = msg.agvPosition.x, msg.agvPosition.y, msg.agvPosition.theta
        cap = self.battery_capacity(agv)
        battery = cap * min(max(msg.batteryState.batteryCharge, 0.0), 100.0) / 100.0
        was_driving = agv.driving
        agv.driving = msg.driving
        agv.charging = msg.batteryState.charging
        agv.reported_order = msg.orderId
        agv.reported_update = msg.orderUpdateId
        agv.pending_nodes = len(msg.nodeStates)
        agv.pending_edges = len(msg.edgeStates)
        agv.running_actions = sum(
            s.actionStatus in ("RUNNING", "INITIALIZING", "PAUSED") for s in msg.actionStates
        )
        if msg.agvPosition is not None and not agv.position_ok:
            agv.position_ok = True
            self.counts["position_recovered"] += 1
            log.info("%s: plausible position again (%.2f, %.2f)", agv.serial, agv.x, agv.y)
        if (
            agv.order is not None
            and not agv.accepted
            and msg.orderId == agv.order.orderId
            and msg.orderUpdateId >= agv.order.orderUpdateId
        ):
            agv.accepted = True
            agv.prev_order = None  # an update shown: the order it extended is done with
            agv.backoff_s = 0.0  # an order taken: the back-off starts afresh
        agv.t_state = agv.t_pos = t
        agv.seen = True
        fatal = any(e.errorLevel == "FATAL" for e in msg.errors)
        out: list[Outgoing] = []
        self._track_leg(agv, was_driving, msg, t, battery)
        agv.battery_wh = battery
        self._project(agv)
        statuses: dict[str, str] = {s.actionId: s.actionStatus for s in msg.actionStates}
        refused: list[str] = []
        for action_id, status in statuses.items():
            if agv.action_status.get(action_id) != status:
                why = self._action_refused(agv, msg, action_id, status)
                if why:
                    refused.append(action_id)
                    if agv.refused_actions.get(action_id) == (status, why):
                        continue  # counted when first seen
                    agv.refused_actions[action_id] = (status, why)
                    if status == "FINISHED":  # not a completion: refused, counted, logged
                        self._refuse(why, agv.serial, f"{action_id[:60]} FINISHED")
                    else:
                        self.ignored[why] += 1
                    continue
                self._on_action(agv, action_id, status, t)
        for action_id in refused:  # the twin keeps what it believed of them
            old = agv.action_status.get(action_id)
            if old is None:
                del statuses[action_id]
            else:
                statuses[action_id] = old
        if agv.refused_actions and len(agv.refused_actions) > len(refused):
            agv.refused_actions = {a: agv.refused_actions[a] for a in refused}
        agv.action_status = statuses
        self._order_errors(agv, msg)
        if agv.cancel_id:
            out += self._cancel_outcome(agv, statuses)
        if agv.readopt:
            self._readopt(agv)
        if fatal and not agv.fatal:
            self._fault(agv, "error")
        agv.fatal = fatal
        if agv.fault and not fatal:
            out += self._recover(agv)
        if agv.order is not None and self._order_done(agv):
            self._close_order(agv)
        if (
            wall is not None
            and agv.free_wall is None
            and self.queue
            and agv.hold_until_t <= self.now
            and self.is_free(agv)
        ):
            agv.free_wall = wall  # free with work waiting: the dispatch latency starts
        return out

    def _order_errors(self: MasterCore, agv: AgvTwin, msg: State) -> None:
        """The errors the AGV reports against the master's messages (VDA 5050 2.0 section
        6.10.6: ``errorReferences`` name the ``topic``, ``headerId``, ``orderId``,
        ``actionId``...). An error new in this state, or one that names the current order, that
        is about an order (any :func:`order_error` type or reference) rejects the current order
        if the AGV does not run it: the task goes back to the queue, the order is never sent
        again, and the AGV backs off. An error naming ``instantActions`` or the pending
        cancel's actionId refuses the cancel."""
        keys = frozenset(_error_key(e) for e in msg.errors)
        new = keys - agv.error_keys
        agv.error_keys = keys
        order = agv.order
        for e in msg.errors:
            refs = _references(e)
            if agv.cancel_id and (
                refs.get("topic") == "instantActions" or refs.get("actionId") == agv.cancel_id
            ):
                if _error_key(e) in new:
                    self._cancel_refused(agv, f"{e.errorType}: {e.errorDescription or ''}")
                continue
            if not order_error(e.errorType, refs):
                continue
            named = refs.get("orderId")
            if self._update_pending(agv) and _error_key(e) in new:
                assert order is not None  # an update is pending
                if named is None or named == order.orderId:
                    self._update_rejected(agv, f"{e.errorType}: {e.errorDescription or ''}")
                    order = agv.order
                    continue
            if order is None or agv.reported_order == order.orderId:
                if _error_key(e) in new:
                    self.counts["order_errors_ignored"] += 1  # about an order it runs, or none
                continue
            if named is not None and named != order.orderId:
                continue  # about an older order
            if named is None and _error_key(e) not in new:
                continue  # an old error still shown
            self._order_rejected(agv, f"{e.errorType}: {e.errorDescription or ''}")
            order = None

    def _readopt(self: MasterCore, agv: AgvTwin) -> None:
        """The first state after a restart of the master: the AGV runs the stored order (it
        carries on), or it does not and had taken it (the order is over: the task, unless
        its inspection FINISHED meanwhile, goes back to the queue), or it has not taken it yet
        (it may still: the resend logic goes on)."""
        agv.readopt = False
        self.counts["readopted"] += 1
        order = agv.order
        if order is None or agv.cancel_id:
            return
        if agv.reported_order == order.orderId:
            agv.accepted = agv.reported_update >= order.orderUpdateId or agv.accepted
            return
        if agv.accepted:
            task = self.tasks.get(agv.task) if agv.task is not None else None
            if task is not None and task.robot == agv.index:
                self._requeue(task)
            self.counts["orders_over_on_readopt"] += 1
            self._close_order(agv)

    def _order_rejected(self: MasterCore, agv: AgvTwin, why: str) -> None:
        order = agv.order
        assert order is not None
        self.counts["orders_rejected"] += 1
        agv.rejected.add(order.orderId)
        task = self.tasks.get(agv.task) if agv.task is not None else None
        log.info(
            "%s: order %s rejected (%s); task %s back to the queue",
            agv.serial,
            order.orderId,
            why,
            agv.task,
        )
        if task is not None and task.robot == agv.index:
            self._requeue(task)
        self._close_order(agv)
        self._back_off(agv, "order rejected")

    def _back_off(self: MasterCore, agv: AgvTwin, why: str) -> None:
        """No order to ``agv`` for a while: ``backoff_s`` the first time, twice the last
        back-off after each further rejection or fault, at most ``backoff_max_s``."""
        agv.backoff_s = min(max(2.0 * agv.backoff_s, self.backoff_s), self.backoff_max_s)
        agv.backoff_until_t = max(agv.backoff_until_t, self.now + agv.backoff_s)
        self.counts["backoffs"] += 1
        log.info("%s: backs off %.1f s (%s)", agv.serial, agv.backoff_s, why)

    # ------------------------------------------------------------------ cancel
    def _cancel_outcome(self: MasterCore, agv: AgvTwin, statuses: dict[str, str]) -> list[Outgoing]:
        """A pending cancel is confirmed by its action FINISHED, by the AGV no longer running
        the order it had taken, or by that order being over; refused by its action FAILED (or
        an error naming it, :meth:`_order_errors`; unanswered: :meth:`Dispatch.tick`)."""
        status = statuses.get(agv.cancel_id)
        if status == "FAILED":
            self._cancel_refused(agv, "cancelOrder FAILED")
            return []
        order = agv.order
        if (
            status == "FINISHED"
            or order is None
            or (agv.accepted and agv.reported_order != order.orderId)
            or self._order_done(agv)
        ):
            return self._cancel_confirmed(agv)
        return []

    def _cancel_confirmed(self: MasterCore, agv: AgvTwin) -> list[Outgoing]:
        self.counts["cancels_confirmed"] += 1
        then = agv.preempt_for
        agv.cancel_id, agv.cancel_order, agv.preempt_for = "", "", None
        task = self.tasks.get(agv.task) if agv.task is not None else None
        log.info("%s: cancel confirmed (task %s)", agv.serial, agv.task)
        if task is not None and task.robot == agv.index and task.state is not TaskState.DONE:
            self._requeue(task)
        if then is not None:
            self.counts["preempted"] += 1
        self._close_order(agv)
        alarm = self.tasks.get(then) if then is not None else None
        if alarm is not None and alarm.state is TaskState.WAITING and self.is_free(agv):
            return [self._task_order(agv, alarm, None)]
        return []

    def _cancel_refused(self: MasterCore, agv: AgvTwin, why: str) -> None:
        """The AGV refused the cancel (or never answered): its order runs on, and the alarm
        it was to take waits for another AGV."""
        self.counts["cancels_refused"] += 1
        log.info(
            "%s: cancel of %s refused (%s); task %s runs on",
            agv.serial,
            agv.cancel_order,
            why,
            agv.task,
        )
        agv.cancel_id, agv.cancel_order, agv.preempt_for = "", "", None

    def _track_leg(
        self: MasterCore, agv: AgvTwin, was_driving: bool, msg: State, t: float, battery: float
    ) -> None:
        """Feed the calibrator: a leg is the span an AGV drives one order's path (or the path
        an order update appended, :mod:`desim.fleet.updates`)."""
        if msg.driving and not was_driving and agv.next_kind and agv.next_path is not None:
            # it drives on along the appended path (the state that shows the inspection ended)
            agv.leg_start_t, agv.leg_battery_wh = t, battery
            self.calibrator.feed(
                LegStart(t, agv.index, agv.next_task, "task", agv.next_path.length_m, 0.0, t, ())
            )
        elif msg.driving and not was_driving and agv.path is not None:
            agv.leg_start_t, agv.leg_battery_wh = t, battery
            self.calibrator.feed(
                LegStart(t, agv.index, agv.task, "task", agv.path.length_m, 0.0, t, ())
            )
        elif (
            not msg.driving and was_driving and agv.leg_start_t is not None and agv.path is not None
        ):
            if not msg.nodeStates and agv.reported_order == (
                agv.order.orderId if agv.order else ""
            ):
                used = max(agv.leg_battery_wh - battery, 0.0)
                self.calibrator.feed(
                    LegEnd(t, agv.index, agv.task, agv.x, agv.y, agv.path.length_m, used, False)
                )
            agv.leg_start_t = None

    def _on_action(self: MasterCore, agv: AgvTwin, action_id: str, status: str, t: float) -> None:
        task_id = self._task_of_action.get(action_id)
        if task_id is None:
            return
        task = self.tasks.get(task_id)
        if status == "RUNNING" and agv.inspect_start_t is None:
            agv.inspect_start_t = t
            if task is not None and task.robot == agv.index:
                task.state = TaskState.IN_SERVICE
                if task.start_t is None:
                    task.start_t = t
        elif status == "FINISHED":
            if task is not None and task.state is not TaskState.DONE:
                if agv.inspect_start_t is not None and task.service_s > 0:
                    self.calibrator.feed(
                        TaskArrived(t, task.id, task.point, task.kind, 1, 0.0, None, False)
                    )
                    self.calibrator.feed(
                        InspectStart(
                            agv.inspect_start_t,
                            agv.index,
                            task.id,
                            t - agv.inspect_start_t,
                            task.remaining_s,
                        )
                    )
                self._complete(task, agv)
            agv.inspect_start_t = None
            self._promote(agv, task_id)
        elif status == "FAILED":
            agv.inspect_start_t = None
            if task is not None and task.robot == agv.index and task.state is not TaskState.DONE:
                self._requeue(task)
            if task is not None and agv.task == task.id:
                agv.task = None
            self._promote(agv, task_id)

    def _recover(self: MasterCore, agv: AgvTwin) -> list[Outgoing]:
        cause = agv.fault
        agv.fault = ""
        self.counts["recovered"] += 1
        if cause in ("connectionbroken", "offline", "stale"):
            self.counts["reconnects"] += 1
        log.info("%s: recovered from %s", agv.serial, cause)
        self._back_off(agv, f"fault {cause}")
        out: list[Outgoing] = []
        dropped, agv.dropped_update = agv.dropped_update, False
        if agv.order is None or agv.cancel_id:
            return out
        running = agv.reported_order == agv.order.orderId and not self._order_done(agv)
        if running and dropped:
            # it runs an update whose appended task went back to the queue at the fault:
            # the order is cancelled (both its tasks wait for the next decisions)
            agv.task = None
            out.append(self._cancel(agv))
            return out
        task = self.tasks.get(agv.task) if agv.task is not None else None
        if (
            running
            and agv.order_kind == "task"
            and task is not None
            and task.state is TaskState.WAITING
        ):
            self.queue.remove(task)  # nobody took it meanwhile: it carries on
            task.state = TaskState.ASSIGNED
            task.robot = agv.index
            self.counts["reclaimed"] += 1
        elif running and agv.order_kind == "task":
            # another AGV holds the task now: this one does not, and cancels its order
            agv.task = None
            out.append(self._cancel(agv))
        elif not running:
            # it does not run the order (a restart, a lost order): the order is over; its task
            # went back to the queue with the fault
            if task is not None and task.robot == agv.index:
                self._requeue(task)
            self.counts["orders_dropped_on_recovery"] += 1
            self._close_order(agv)
        return out

    def _order_done(self: MasterCore, agv: AgvTwin) -> bool:
        order = agv.order
        if order is None or agv.reported_order != order.orderId or agv.pending_nodes:
            return False
        ids = [a.actionId for n in order.nodes for a in n.actions]
        return all(agv.action_status.get(i) in ("FINISHED", "FAILED") for i in ids)

    def _close_order(self: MasterCore, agv: AgvTwin) -> None:
        self._drop_next(agv)  # work an order update appended and not begun: back to the queue
        agv.prev_order = None
        agv.order, agv.order_kind, agv.path = None, "", None
        agv.task = None
        agv.accepted, agv.resends = False, 0

    # ------------------------------------------------------------------ prediction
    def _project(self: MasterCore, agv: AgvTwin) -> None:
        """Arc length of the reported position on the order's path (nearest segment; plain
        Python: a path has a handful of corners, where numpy's call overhead dominates)."""
        path = agv.path
        if path is None:
            return
        wp = agv.path_xy
        if wp is None or agv.path_xy_of is not path:
            wp = agv.path_xy = [(float(x), float(y)) for x, y in path.waypoints]
            agv.path_cum = [float(c) for c in path.cumulative]
            agv.path_xy_of = path
        px, py = agv.x, agv.y
        best, best_s = math.inf, 0.0
        for i in range(len(wp) - 1):
            (ax, ay), (bx, by) = wp[i], wp[i + 1]
            dx, dy = bx - ax, by - ay
            seg2 = dx * dx + dy * dy
            u = (
                0.0
                if seg2 <= 1e-12
                else min(max(((px - ax) * dx + (py - ay) * dy) / seg2, 0.0), 1.0)
            )
            ex, ey = ax + dx * u - px, ay + dy * u - py
            d2 = ex * ex + ey * ey
            if d2 < best:
                best, best_s = d2, agv.path_cum[i] + u * math.sqrt(seg2)
        agv.path_s = best_s

    def predict_xy(self: MasterCore, agv: AgvTwin, t: float) -> tuple[float, float]:
        """Where the twin believes the AGV is at simulated time ``t``."""
        since = max(agv.t_state, agv.t_pos)  # the last position (a state, a visualization)
        if not agv.driving or agv.path is None or t <= since:
            return (agv.x, agv.y)
        s = agv.path_s + self.nominal_speed(agv) * (t - since)
        return agv.path.position_at(min(s, agv.path.length_m))

    def predict_battery(self: MasterCore, agv: AgvTwin, t: float) -> float:
        """The battery (Wh) the twin believes the AGV has at simulated time ``t``."""
        dt = max(t - agv.t_state, 0.0)
        sc = self.scenario.robots
        if agv.charging:
            return min(agv.battery_wh + sc.charge_w * dt / 3600.0, self.battery_capacity(agv))
        if agv.driving:
            return max(
                agv.battery_wh - self.calibrator.move_wh_per_m * self.nominal_speed(agv) * dt, 0.0
            )
        return agv.battery_wh
