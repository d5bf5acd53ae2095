"""Frames from a trace: a recorded run indexed by robot and task, asked for any time t.

:class:`TraceTimeline` reads the records once and keeps, per robot, its status changes, its
legs (start time, waypoints, speed, where it ended) and its battery at every activity boundary;
per task, its state changes. :meth:`TraceTimeline.frame_at` then answers in about the time of a
binary search per robot, in any order of t (the time slider jumps back and forth).

Battery between two boundaries is interpolated linearly: every activity of the plant changes the
battery at a constant rate (idle and queued draw, travel at constant speed, service pro rata,
charging at constant power), and the trace carries the energy of each activity at its end, so
the boundaries are exact. The one jump is a battery swap at the repair after ``battery_empty``.
A trace does not carry the initial battery; the scenario does (``initial_battery_frac``).
Tasks carried into a run rebuilt from a snapshot (``task_carried``) have no point in the trace
and are not drawn.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from desim.fold import TraceFold
from desim.metrics import MetricsFold, RunMetrics
from desim.queues import EnergyDeficit
from desim.records import Status
from desim.scenario import Scenario
from desim.station import StationMap
from desim.trace import (
    Assigned,
    ChargeEnd,
    ChargeStart,
    Dropped,
    Fault,
    IdleEnd,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Repaired,
    Requeued,
    RunEnd,
    RunStart,
    TaskArrived,
    TraceEvent,
    read_trace,
)
from planning import Path

from .frames import (
    Frame,
    MetricsView,
    RobotFrame,
    TaskFrame,
    metrics_view,
    remaining_path,
    stack_slots,
)

__all__ = ["TraceTimeline"]

_AFTER_S = 1e-6


@dataclass(slots=True)
class _Leg:
    t0: float
    path: Path
    speed: float
    t1: float = math.inf  # when it ended (inf: still going when the trace stops)
    end: tuple[float, float] | None = None
    distance_m: float = math.inf


@dataclass(slots=True)
class _RobotLog:
    status_t: list[float] = field(default_factory=list)
    status_v: list[tuple[Status, int | None]] = field(default_factory=list)
    legs: list[_Leg] = field(default_factory=list)
    leg_t: list[float] = field(default_factory=list)
    knot_t: list[float] = field(default_factory=list)
    knot_before: list[float] = field(default_factory=list)
    knot_after: list[float] = field(default_factory=list)
    battery: float = 0.0  # running value while reading
    tail_rate_wh_s: float = 0.0  # battery change after the last knot (an activity left open)
    status: Status = Status.IDLE
    task: int | None = None
    purpose: str = "task"
    empty_fault: bool = False

    def set(self, t: float, status: Status | None = None, task: int | None | str = "keep") -> None:
        if status is not None:
            self.status = status
        if task != "keep":
            self.task = task  # type: ignore[assignment]
        self.status_t.append(t)
        self.status_v.append((self.status, self.task))

    def knot(self, t: float, before: float, after: float | None = None) -> None:
        self.knot_t.append(t)
        self.knot_before.append(before)
        self.knot_after.append(before if after is None else after)
        self.battery = self.knot_after[-1]


@dataclass(slots=True)
class _TaskLog:
    id: int
    point: int
    priority: int
    emergent: bool
    deadline_t: float | None
    arrival_t: float
    end_t: float = math.inf
    state_t: list[float] = field(default_factory=list)
    state_v: list[tuple[str, int | None]] = field(default_factory=list)


class TraceTimeline(TraceFold):
    """A recorded run, asked for frames at any time (see the module docstring)."""

    def __init__(self, events: Iterable[TraceEvent], station: StationMap, scenario: Scenario):
        self.events = list(events)
        if not self.events or not isinstance(self.events[0], RunStart):
            raise ValueError("trace does not start with a run_start record")
        self.start: RunStart = self.events[0]
        self.station = station
        self.capacity_wh = self.start.battery_wh
        self.levels = self.start.levels
        self.t_start = self.start.t
        self.t_end = self.events[-1].t
        self.end_t: float | None = None
        self._times = [ev.t for ev in self.events]
        spec = scenario.robots
        initial = self.capacity_wh * spec.initial_battery_frac
        self._initial_wh = initial
        self._idle_wh_s = spec.idle_w / 3600.0
        self._charge_wh_s = spec.charge_w / 3600.0
        self._move_wh_per_m = spec.move_wh_per_m * (1 + scenario.noise.energy_bias)
        self._tasks_spec = scenario.tasks
        self._task_wh: dict[int, tuple[float, float]] = {}  # task -> (inspect Wh, nominal s)
        self.robots = [_RobotLog(battery=initial) for _ in range(self.start.robots)]
        for r in self.robots:
            r.tail_rate_wh_s = -self._idle_wh_s
        self.tasks: dict[int, _TaskLog] = {}
        self.read(self.events)
        self._task_order = sorted(self.tasks.values(), key=lambda k: (k.arrival_t, k.id))
        self._arrivals = [k.arrival_t for k in self._task_order]
        self._fold: MetricsFold | None = None
        self._deficit: EnergyDeficit | None = None
        self._fed = 0
        self._fold_t = -math.inf

    @classmethod
    def from_file(cls, path: str, station: StationMap, scenario: Scenario) -> TraceTimeline:
        """Read a JSONL trace file (ValueError / OSError on a bad or unreadable file)."""
        return cls(read_trace(path), station, scenario)

    # ------------------------------------------------------------------ reading
    # one handler per record kind (desim.fold.TraceFold): what each record changes
    def _on_task_arrived(self, ev: TaskArrived) -> None:
        t = ev.t
        log = _TaskLog(ev.task, ev.point, ev.priority, ev.emergent, ev.deadline_t, t)
        self._task_wh[ev.task] = self._inspect_wh(ev.task_kind, ev.service_s)
        log.state_t.append(t)
        log.state_v.append(("waiting", None))
        self.tasks[ev.task] = log

    def _on_assigned(self, ev: Assigned) -> None:
        t = ev.t
        self._task_state(ev.task, t, "assigned", ev.robot)
        self.robots[ev.robot].set(t, task=ev.task)

    def _on_requeued(self, ev: Requeued) -> None:
        t = ev.t
        self._task_state(ev.task, t, "waiting", None)

    def _on_dropped(self, ev: Dropped) -> None:
        t = ev.t
        if ev.task in self.tasks:
            self.tasks[ev.task].end_t = t

    def _on_leg_start(self, ev: LegStart) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.purpose = ev.purpose
        r.knot(t, r.battery)
        r.legs.append(_Leg(t, Path.from_waypoints(ev.waypoints), ev.speed_mps))
        r.leg_t.append(t)
        moving = Status.TRAVELLING if ev.purpose == "task" else Status.TO_DOCK
        r.set(t, moving, ev.task if ev.purpose == "task" else None)
        r.tail_rate_wh_s = -self._move_wh_per_m * ev.speed_mps  # nominal: the leg's own is unknown

    def _on_leg_end(self, ev: LegEnd) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        if not r.legs:  # a leg already running when a resumed run's trace starts
            r.legs.append(
                _Leg(self.t_start, Path.from_waypoints([(ev.x, ev.y), (ev.x, ev.y)]), 0.0)
            )
            r.leg_t.append(self.t_start)
        leg = r.legs[-1]
        leg.t1, leg.end, leg.distance_m = t, (ev.x, ev.y), ev.distance_m
        r.knot(t, r.battery - ev.energy_wh)
        r.tail_rate_wh_s = -self._idle_wh_s
        if ev.interrupted:
            r.set(t, Status.IDLE, None)
        else:
            r.set(t, Status.QUEUED if r.purpose == "dock" else Status.IDLE)

    def _on_inspect_start(self, ev: InspectStart) -> None:
        t = ev.t
        self._task_state(ev.task, t, "in_service", ev.robot)
        r = self.robots[ev.robot]
        r.knot(t, r.battery)
        r.set(t, Status.INSPECTING)
        r.tail_rate_wh_s = -self._service_wh(ev) / ev.service_s if ev.service_s > 0 else 0.0

    def _on_inspect_end(self, ev: InspectEnd) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.knot(t, r.battery - ev.energy_wh)
        r.set(t, Status.IDLE, None)
        r.tail_rate_wh_s = -self._idle_wh_s
        if ev.completed and ev.task in self.tasks:
            self.tasks[ev.task].end_t = t

    def _on_idle_end(self, ev: IdleEnd) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.knot(t, r.battery - ev.energy_wh)

    def _on_charge_start(self, ev: ChargeStart) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.knot(t, ev.battery_wh)
        r.set(t, Status.CHARGING)
        r.tail_rate_wh_s = self._charge_wh_s

    def _on_charge_end(self, ev: ChargeEnd) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.knot(t, ev.battery_wh)
        r.set(t, Status.IDLE)
        r.tail_rate_wh_s = -self._idle_wh_s

    def _on_fault(self, ev: Fault) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.empty_fault = ev.cause == "battery_empty"
        r.knot(t, r.battery)
        r.set(t, Status.FAILED, None)
        r.tail_rate_wh_s = 0.0

    def _on_repaired(self, ev: Repaired) -> None:
        t = ev.t
        r = self.robots[ev.robot]
        r.knot(t, r.battery, self.capacity_wh if r.empty_fault else r.battery)
        r.empty_fault = False
        r.set(t, Status.IDLE)
        r.tail_rate_wh_s = -self._idle_wh_s

    def _on_run_end(self, ev: RunEnd) -> None:
        t = ev.t
        self.end_t = t

    def _inspect_wh(self, kind: str, service_s: float) -> tuple[float, float]:
        spec = self._tasks_spec
        if kind == "alarm":
            return (spec.emergent.inspect_wh, service_s)
        k = spec.kinds.get(kind)
        return (k.inspect_wh if k is not None else 0.0, service_s)

    def _service_wh(self, ev: InspectStart) -> float:
        """Energy of this stretch of service: pro rata of what is left (as the plant does)."""
        wh, full_s = self._task_wh.get(ev.task, (0.0, 0.0))
        return wh * ev.nominal_s / full_s if full_s > 0 else 0.0

    def _task_state(self, task: int, t: float, state: str, robot: int | None) -> None:
        log = self.tasks.get(task)
        if log is not None:
            log.state_t.append(t)
            log.state_v.append((state, robot))

    # ------------------------------------------------------------------ asking
    def frame_at(self, t: float, metrics: bool = True) -> Frame:
        """The frame at time ``t`` (s): the state after every record stamped before t. Past
        the last record (or at the end of a finished run) it is the state after all records,
        at the last record's time."""
        q = self._query_t(t)
        robots = tuple(self._robot_at(i, r, q) for i, r in enumerate(self.robots))
        tasks = self._tasks_at(q)
        view = self._metrics(q, tasks) if metrics else None
        finished = self.end_t is not None and q >= self.end_t
        return Frame(min(max(t, self.t_start), self.t_end), robots, tasks, (), view, finished)

    def metrics_at(self, t: float) -> MetricsView:
        """The panel's figures at time ``t`` (s) alone."""
        q = self._query_t(t)
        return self._metrics(q, self._tasks_at(q))

    def run_metrics(self) -> RunMetrics:
        """The metrics of the whole recorded run (:mod:`desim.metrics`)."""
        fold, _ = self._fold_to(self.t_end + 1.0)
        return fold.result()

    def _query_t(self, t: float) -> float:
        """``t`` held within the trace; just after the last record once past it (a millionth
        of a second, far below the trace's rounding)."""
        if t > self.t_end or (t >= self.t_end and self.end_t is not None):
            return self.t_end + _AFTER_S
        return max(t, self.t_start)

    def history(self, samples: int = 300) -> list[MetricsView]:
        """Figures at ``samples`` evenly spaced times over the whole trace (for the plots)."""
        span = self.t_end - self.t_start
        return [self.metrics_at(self.t_start + span * k / samples) for k in range(samples + 1)]

    def _metrics(self, t: float, tasks: tuple[TaskFrame, ...]) -> MetricsView:
        fold, deficit = self._fold_to(t)
        queue = [0] * self.levels
        for task in tasks:
            if task.state == "waiting":
                queue[task.priority - 1] += 1
        t_shown = min(t, self.t_end)
        return metrics_view(
            fold.result(end_t=t_shown), t_shown, tuple(queue), len(tasks), deficit.value(t_shown)
        )

    def _robot_at(self, i: int, r: _RobotLog, t: float) -> RobotFrame:
        k = bisect.bisect_left(r.status_t, t) - 1
        status, task = r.status_v[k] if k >= 0 else (Status.IDLE, None)
        heading: float | None = None
        rest: tuple[tuple[float, float], ...] = ()
        j = bisect.bisect_left(r.leg_t, t) - 1
        if j < 0:
            dock = self.station.docks[i % len(self.station.docks)]
            x, y = self.station.grid.cell_center_xy(dock)
        else:
            leg = r.legs[j]
            if t <= leg.t1:  # still on the leg (its end record is not before t)
                s = min(leg.speed * (t - leg.t0), leg.distance_m, leg.path.length_m)
                x, y = leg.path.position_at(s)
                heading = leg.path.heading_at(s)
                rest = remaining_path(leg.path, s)
            else:
                x, y = leg.end  # type: ignore[misc]
        return RobotFrame(
            i, x, y, heading, status.value, self._battery_at(r, t) / self.capacity_wh, task, rest
        )

    def _battery_at(self, r: _RobotLog, t: float) -> float:
        n = bisect.bisect_left(r.knot_t, t)
        if n == 0:
            t0, b0 = self.t_start, self._initial_wh
        else:
            t0, b0 = r.knot_t[n - 1], r.knot_after[n - 1]
        if n == len(r.knot_t):  # the activity still open when the trace stops
            return min(max(b0 + r.tail_rate_wh_s * (t - t0), 0.0), self.capacity_wh)
        t1, b1 = r.knot_t[n], r.knot_before[n]
        if t1 <= t0:
            return b1
        return b0 + (b1 - b0) * (t - t0) / (t1 - t0)

    def _tasks_at(self, t: float) -> tuple[TaskFrame, ...]:
        grid = self.station.grid
        points = self.station.points
        n = bisect.bisect_left(self._arrivals, t)
        out = []
        for log in self._task_order[:n]:
            if log.end_t < t:
                continue
            k = bisect.bisect_left(log.state_t, t) - 1
            state, robot = log.state_v[k]
            x, y = grid.cell_center_xy(points[log.point].cell)
            late = log.deadline_t is not None and t > log.deadline_t
            out.append(
                TaskFrame(
                    log.id, log.point, x, y, log.priority, log.emergent, state, late, robot,
                    0, log.arrival_t, log.deadline_t,
                )
            )  # fmt: skip
        out.sort(key=lambda k: k.id)
        return stack_slots(out)

    def _fold_to(self, t: float) -> tuple[MetricsFold, EnergyDeficit]:
        """The metrics fold and energy deficit fed with every record before ``t``, or with all
        of them once the run has ended (restarted when t goes back)."""
        if self._fold is None or self._deficit is None or t < self._fold_t:
            self._fold = MetricsFold()
            self._deficit = EnergyDeficit(self.start.budget_wh_per_slot, self.start.slot_s)
            self._deficit.slot = int(self.start.t // self.start.slot_s)
            self._fed = 0
        stop = max(bisect.bisect_left(self._times, t), 1)  # run_start always
        for ev in self.events[self._fed : stop]:
            self._fold.feed(ev)
            if isinstance(ev, LegEnd | InspectEnd | IdleEnd):
                self._deficit.add(ev.t, ev.energy_wh)
        self._fed = max(self._fed, stop)
        self._fold_t = t
        return self._fold, self._deficit
