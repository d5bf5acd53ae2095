"""Master control's state logic, without a broker: a twin of the fleet fed by VDA 5050 messages.

:class:`MasterCore` takes messages in (:meth:`~MasterCore.receive`: topic, raw payload) and
gives messages out (a list of :class:`Outgoing`); :meth:`~MasterCore.tick` brings it to a
simulated instant. It keeps:

- the **tasks**: routine ones from the scenario's schedule (the same arrivals the plant draws
  for the seed, :class:`~desim.fleet.common.TaskSchedule`), alarms from the alarm topic, in the
  plant's multi-level queue; each is completed by the FINISHED ``inspect`` action that names it;
- the **twin of each AGV** (:class:`AgvTwin`): position, heading, battery, what it runs, and a
  prediction of its position between reports (along the order's path at the calibrated speed);
  the error of that prediction at each report is the twin's tracking error;
- a :class:`desim.twin.Calibrator` fed with the legs and inspections the reports show, whose
  estimates the allocators see.

The orders it sends are built in :mod:`desim.fleet.orders`, its reports in
:mod:`desim.fleet.report` (mixins of :class:`MasterCore`).

At a decision epoch (an AGV free and tasks waiting, as in the plant) it builds the plant's own
:class:`~desim.decision.Decision` through a :class:`~desim.sim.Simulation` set to the fleet's
state (:mod:`desim.fleet.decide`), asks the policy, and turns the answer into an order.

Faults on the bus: an AGV whose connection breaks (last will), whose state goes stale or that
reports a FATAL error is faulted: its task goes back to the queue; a fresh state recovers it
(and reclaims the task if the AGV still runs it and nobody took it). Duplicate, late or
out-of-order messages (headerId, timestamp) are ignored and counted; messages that do not parse,
fail the model, name an unknown AGV or carry absurd values are rejected and counted. An order
that the AGV's state does not show after ``resend_s`` is sent again.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel, ValidationError

from desim.fleet.common import (
    ALARM_TOPIC,
    INTERFACE,
    MANUFACTURER,
    HeaderIds,
    Outgoing,
    SimClock,
    TaskSchedule,
    agv_serials,
    only_routine,
)
from desim.fleet.decide import DecisionBoard
from desim.fleet.messages import (
    Connection,
    Order,
    State,
    parse_timestamp,
)
from desim.fleet.orders import Orders
from desim.fleet.report import Reports
from desim.policy import Policy
from desim.queues import TaskQueue
from desim.records import Status, Task, TaskState
from desim.scenario import Scenario
from desim.station import StationMap, build_station
from desim.trace import InspectStart, LegEnd, LegStart, TaskArrived
from desim.twin import Calibrator
from planning import Path

__all__ = ["AgvTwin", "MasterCore"]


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


class MasterCore(Orders, Reports):
    """Master control of one fleet. ``policy`` is already reset; ``clock`` maps message
    timestamps to simulated seconds. ``serials`` default to ``agv0..agv{M-1}``."""

    def __init__(
        self,
        scenario: Scenario,
        policy: Policy,
        seed: int,
        clock: SimClock,
        *,
        serials: list[str] | None = None,
        manufacturer: str = MANUFACTURER,
        station: StationMap | None = None,
        stale_s: float = 60.0,
        resend_s: float = 15.0,
        validate_incoming: bool = False,
    ):
        self.scenario = scenario
        self.policy = policy
        self.seed = seed
        self.clock = clock
        self.station = station if station is not None else build_station(scenario)
        self.manufacturer = manufacturer
        serials = serials if serials is not None else agv_serials(scenario.robots.count)
        self.agvs = [AgvTwin(s, i) for i, s in enumerate(serials)]
        self._by_serial = {a.serial: a for a in self.agvs}
        self.schedule = TaskSchedule(only_routine(scenario), seed, self.station)
        self.queue = TaskQueue(scenario.tasks.levels)
        self.tasks: dict[int, Task] = {}
        self.next_task_id = 0
        self.calibrator = Calibrator(scenario, scenario.twin.calibration_rate)
        self.board = DecisionBoard(scenario, seed, self.station)
        self.stale_s = stale_s
        self.resend_s = resend_s
        self.validate_incoming = validate_incoming
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.position_errors: list[float] = []  # twin's prediction vs each report (m)
        self.position_errors_moving: list[float] = []  # the same, reports of a moving AGV
        self.dispatch_latency_s: list[float] = []  # wall seconds, free report -> order out
        self.completed: list[int] = []
        self.dropped: list[int] = []
        self.now = 0.0
        self._last_header: dict[tuple[str, str], tuple[int, float]] = {}
        self._task_of_action: dict[str, int] = {}
        self._order_seq = 0
        self._headers = HeaderIds(self.manufacturer, clock)
        self._preempt_asked: set[int] = set()
        self._cancel_pending: list[AgvTwin] = []
        self._wills: set[tuple[str, int, str]] = set()
        self._seen_errors: set[tuple[str, str, str, str]] = set()

    # ------------------------------------------------------------------ input
    def receive(self, topic_: str, payload: bytes, wall: float | None = None) -> list[Outgoing]:
        """Handle one message from the bus; never raises for bad input (it is counted)."""
        self.counts["received"] += 1
        if topic_ == ALARM_TOPIC:
            try:
                data = json.loads(payload)
            except (ValueError, UnicodeDecodeError, RecursionError):
                return self._reject("not_json")
            return self._on_alarm(data)
        parts = topic_.split("/")
        if len(parts) != 5 or "/".join(parts[:2]) != INTERFACE:
            return self._reject("unknown_topic")
        _, _, manufacturer, serial, sub = parts
        agv = self._by_serial.get(serial)
        if agv is None or manufacturer != self.manufacturer:
            return self._reject("unknown_agv")
        data = payload
        if sub == "state":
            msg = self._parse(State, data, sub)
            if msg is None:
                return []
            if not self._plausible(msg):
                return self._reject("implausible")
            if not self._fresh(agv, sub, msg.headerId, msg.timestamp):
                return []
            return self._on_state(agv, msg, wall)
        if sub == "connection":
            msg = self._parse(Connection, data, sub)
            if msg is None:
                return []
            if msg.connectionState == "CONNECTIONBROKEN":
                # the last will was registered (header and all) before the ONLINE that
                # followed it, so only an exact repeat of it is a duplicate
                key = (agv.serial, msg.headerId, msg.timestamp)
                if key in self._wills:
                    self.ignored["duplicate"] += 1
                    return []
                self._wills.add(key)
            elif not self._fresh(agv, sub, msg.headerId, msg.timestamp):
                return []
            return self._on_connection(agv, msg)
        if sub in ("visualization", "factsheet", "order", "instantActions"):
            self.ignored["not_for_master"] += 1
            return []
        return self._reject("unknown_topic")

    def _reject(self, why: str) -> list[Outgoing]:
        self.rejected[why] += 1
        return []

    def _parse(self, model: type[BaseModel], payload: bytes, sub: str) -> Any:
        """The message of ``payload`` (pydantic parses the JSON itself, the fast path), or
        None, counted as not JSON or failing the model (``validate_incoming``: the official
        schema too)."""
        try:
            if self.validate_incoming:
                from desim.fleet.schema import schema_errors

                data = json.loads(payload)
                if schema_errors(sub, data):
                    self._reject("schema")
                    return None
                return model.model_validate(data)
            return model.model_validate_json(payload)
        except ValidationError as err:
            kinds = {e["type"] for e in err.errors()}
            self._reject("not_json" if "json_invalid" in kinds else "schema")
            return None
        except (UnicodeDecodeError, RecursionError):
            self._reject("not_json")
            return None
        except (TypeError, ValueError, OverflowError):
            self._reject("schema")
            return None

    def _plausible(self, msg: State) -> bool:
        b = msg.batteryState.batteryCharge
        if not (math.isfinite(b) and -1.0 <= b <= 101.0):
            return False
        p = msg.agvPosition
        if p is None:
            return True
        grid = self.station.grid
        h, w = grid.passable.shape
        span = 10.0 * grid.cell_m * max(h, w)
        return all(math.isfinite(v) and abs(v) < span for v in (p.x, p.y, p.theta))

    def _fresh(self, agv: AgvTwin, sub: str, header_id: int, stamp: str) -> bool:
        """Dedup and ordering per AGV and topic (counted when ignored): the last headerId
        again is a duplicate; a timestamp before the last one, or the same timestamp with a
        lower headerId, is out of order. Time decides otherwise, so that one bogus message
        with a huge headerId cannot shadow the AGV's true reports."""
        try:
            t = self.clock.at(parse_timestamp(stamp))
        except (ValueError, OverflowError, TypeError):
            self._reject("bad_timestamp")
            return False
        if not math.isfinite(t):
            self._reject("bad_timestamp")
            return False
        if t > self.now + max(self.stale_s, 10.0 * self.clock.speed):
            # from the future: accepting it would make every true message after it look late
            self._reject("future_timestamp")
            return False
        last = self._last_header.get((agv.serial, sub))
        if last is not None:
            if header_id == last[0] and t <= last[1]:
                self.ignored["duplicate"] += 1
                return False
            if t < last[1] or (t == last[1] and header_id < last[0]):
                self.ignored["out_of_order"] += 1
                return False
            if header_id <= last[0]:
                # newer but numbered lower: the AGV counts again (a restart), or the higher
                # number came from a bogus message; either way time decides
                self.counts["header_resets"] += 1
        self._last_header[(agv.serial, sub)] = (header_id, t)
        return True

    # ------------------------------------------------------------------ connection
    def _on_connection(self, agv: AgvTwin, msg: Connection) -> list[Outgoing]:
        if msg.connectionState == "ONLINE":
            self.counts["online"] += 1
            # a restarted AGV counts its headerIds from 0 again
            self._last_header.pop((agv.serial, "state"), None)
            return []
        self.counts[
            "connection_broken" if msg.connectionState == "CONNECTIONBROKEN" else "offline"
        ] += 1
        self._fault(agv, msg.connectionState.lower())
        return []

    def _fault(self, agv: AgvTwin, cause: str) -> None:
        if agv.fault:
            return
        agv.fault = cause
        self.counts["faults"] += 1
        self.counts[f"fault_{cause}"] += 1
        if agv.task is not None:
            task = self.tasks.get(agv.task)
            if task is not None and task.state is not TaskState.DONE:
                self._requeue(task)
        agv.driving = False

    def _requeue(self, task: Task) -> None:
        task.state = TaskState.WAITING
        task.robot = None
        self.queue.push(task)
        self.counts["requeued"] += 1
        for a in self.agvs:
            a.hold_until_t = min(a.hold_until_t, self.now)

    # ------------------------------------------------------------------ state
    def _on_state(self, agv: AgvTwin, msg: State, wall: float | None) -> list[Outgoing]:
        t = self.clock.at(parse_timestamp(msg.timestamp))
        self.counts["states"] += 1
        if msg.agvPosition is not None:
            if agv.seen and not agv.fault:
                px, py = self.predict_xy(agv, t)
                err = math.hypot(px - msg.agvPosition.x, py - msg.agvPosition.y)
                self.position_errors.append(err)
                if agv.driving or msg.driving:
                    self.position_errors_moving.append(err)
            agv.x, agv.y, agv.theta = msg.agvPosition.x, msg.agvPosition.y, msg.agvPosition.theta
        cap = self.scenario.robots.battery_wh
        battery = cap * min(max(msg.batteryState.batteryCharge, 0.0), 100.0) / 100.0
        was_driving = agv.driving
        agv.driving = msg.driving
        agv.charging = msg.batteryState.charging
        agv.reported_order = msg.orderId
        agv.pending_nodes = len(msg.nodeStates)
        agv.t_state = t
        agv.seen = True
        fatal = any(e.errorLevel == "FATAL" for e in msg.errors)
        out: list[Outgoing] = []
        self._track_leg(agv, was_driving, msg, t, battery)
        agv.battery_wh = battery
        self._project(agv)
        statuses: dict[str, str] = {s.actionId: s.actionStatus for s in msg.actionStates}
        for action_id, status in statuses.items():
            if agv.action_status.get(action_id) != status:
                self._on_action(agv, action_id, status, t)
        agv.action_status = statuses
        self._order_errors(agv, msg)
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

    def _order_errors(self, agv: AgvTwin, msg: State) -> None:
        """An order error the AGV reports (VDA 5050 errorTypes orderError, orderNoRouteError,
        validationError, ...) for the order the master sent: counted once; if the AGV does not
        run that order, it was rejected: its task goes back to the queue."""
        for e in msg.errors:
            if not (e.errorType.startswith("order") or e.errorType == "validationError"):
                continue
            key = (agv.serial, e.errorType, e.errorDescription or "", json.dumps(e.errorReferences))
            if key in self._seen_errors:
                continue
            self._seen_errors.add(key)
            self.counts["orders_rejected"] += 1
            order = agv.order
            if order is not None and agv.reported_order != order.orderId:
                task = self.tasks.get(agv.task) if agv.task is not None else None
                if task is not None and task.robot == agv.index:
                    self._requeue(task)
                self._close_order(agv)
                agv.hold_until_t = self.now + self.scenario.tasks.wait_s

    def _track_leg(
        self, agv: AgvTwin, was_driving: bool, msg: State, t: float, battery: float
    ) -> None:
        """Feed the calibrator: a leg is the span an AGV drives one order's path."""
        if msg.driving and not was_driving and agv.path is not None:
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

    def _on_action(self, agv: AgvTwin, action_id: str, status: str, t: float) -> None:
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
        elif status == "FAILED":
            agv.inspect_start_t = None
            if task is not None and task.robot == agv.index and task.state is not TaskState.DONE:
                self._requeue(task)
                if agv.task == task.id:
                    agv.task = None

    def _complete(self, task: Task, agv: AgvTwin) -> None:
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

    def _recover(self, agv: AgvTwin) -> list[Outgoing]:
        cause = agv.fault
        agv.fault = ""
        self.counts["recovered"] += 1
        if cause in ("connectionbroken", "offline", "stale"):
            self.counts["reconnects"] += 1
        out: list[Outgoing] = []
        if agv.order is None:
            return out
        running = agv.reported_order == agv.order.orderId and not self._order_done(agv)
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
            out.append(self._cancel(agv))
        elif not running and cause == "error":
            agv.order, agv.order_kind, agv.task, agv.path = None, "", None, None
        return out

    def _order_done(self, agv: AgvTwin) -> bool:
        order = agv.order
        if order is None or agv.reported_order != order.orderId or agv.pending_nodes:
            return False
        ids = [a.actionId for n in order.nodes for a in n.actions]
        return all(agv.action_status.get(i) in ("FINISHED", "FAILED") for i in ids)

    def _close_order(self, agv: AgvTwin) -> None:
        agv.order, agv.order_kind, agv.path = None, "", None
        agv.task = None

    # ------------------------------------------------------------------ prediction
    def _project(self, agv: AgvTwin) -> None:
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

    def predict_xy(self, agv: AgvTwin, t: float) -> tuple[float, float]:
        """Where the twin believes the AGV is at simulated time ``t``."""
        if not agv.driving or agv.path is None or t <= agv.t_state:
            return (agv.x, agv.y)
        s = agv.path_s + self.calibrator.speed_mps * (t - agv.t_state)
        return agv.path.position_at(min(s, agv.path.length_m))

    def predict_battery(self, agv: AgvTwin, t: float) -> float:
        dt = max(t - agv.t_state, 0.0)
        sc = self.scenario.robots
        if agv.charging:
            return min(agv.battery_wh + sc.charge_w * dt / 3600.0, sc.battery_wh)
        if agv.driving:
            return max(
                agv.battery_wh - self.calibrator.move_wh_per_m * self.calibrator.speed_mps * dt, 0.0
            )
        return agv.battery_wh

    # ------------------------------------------------------------------ alarms
    def _on_alarm(self, data: Any) -> list[Outgoing]:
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

    def _add_task(self, point, kind, priority, service_s, inspect_wh, deadline_t, emergent) -> Task:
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
    def tick(self, now: float, wall: float | None = None) -> list[Outgoing]:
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
        self._cancel_pending = []
        for agv in self.agvs:
            if agv.seen and not agv.fault and self.now - agv.t_state > self.stale_s:
                self._fault(agv, "stale")
        self._drop_late()
        out += self._resend()
        out += self._dispatch(wall)
        return out

    def _drop_late(self) -> None:
        if not self.scenario.tasks.drop_late:
            return
        for task in list(self.queue.ordered()):
            if task.deadline_t is not None and task.deadline_t < self.now:
                self.queue.remove(task)
                task.state = TaskState.DROPPED
                del self.tasks[task.id]
                self.dropped.append(task.id)

    def _resend(self) -> list[Outgoing]:
        out = []
        for agv in self.agvs:
            o = agv.order
            if o is None or agv.fault or agv.reported_order == o.orderId:
                continue
            if agv.t_state > agv.order_sent_t + self.resend_s:
                self.counts["resent"] += 1
                out.append(self._send_order(agv, o, resend=True))
        return out

    def is_free(self, agv: AgvTwin) -> bool:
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

    def _dispatch(self, wall: float | None) -> list[Outgoing]:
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

    def _preemptions(self, wall: float | None) -> list[Outgoing]:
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
