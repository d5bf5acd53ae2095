"""Metrics of a run (MODEL.md section 6): pure functions of its trace.

:func:`compute_metrics` folds over the records; :class:`MetricsFold` is the same fold used
online (as a recorder listener) when a long run streams its trace to disk instead of keeping
it. Times in the result are minutes where the name says ``_min``, energies Wh, lengths m.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, fields
from typing import Any

from desim.fold import BusyTime, TraceFold
from desim.queues import EnergyDeficit
from desim.trace import (
    Assigned,
    ChargeEnd,
    ChargeStart,
    Decided,
    Dropped,
    Fault,
    IdleEnd,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Preempted,
    Requeued,
    RunEnd,
    RunStart,
    TaskArrived,
    TaskCarried,
    TraceEvent,
)

__all__ = ["METRIC_LABELS", "MetricsFold", "RunMetrics", "compute_metrics"]

METRIC_LABELS: dict[str, str] = {
    "completion_pct": "completion rate (%)",
    "ceiling_pct": "completion ceiling (%)",
    "emergent_on_time_pct": "emergent on time (%)",
    "energy_wh": "system energy (Wh)",
    "mean_wait_min": "mean waiting time (min)",
    "completion_min": "completion time F (min)",
    "time_in_system_min": "mean time in system (min)",
    "cost": "cost C",
    "distance_m": "moving distance (m)",
    "generated": "tasks generated",
    "completed": "tasks completed",
    "never_started": "tasks never started",
    "mean_backlog": "mean B",
    "mean_deficit_wh": "mean D (Wh)",
    "charged_wh": "energy from chargers (Wh)",
    "charges": "charging sessions",
    "robots_charged": "robots that charged",
    "utilization": "fleet utilization",
    "makespan_min": "last completion (min)",
    "decisions": "decisions",
    "faults": "faults",
    "preempted": "preemptions",
}


@dataclass(frozen=True, slots=True)
class RunMetrics:
    """The metrics of one run (MODEL.md section 6), as PyVRP's ``Result``: typed, frozen.

    Units are in the names: ``_pct`` percent (100 when there is nothing to count), ``_min``
    minutes, ``_wh`` watt-hours, ``_m`` metres; the counts are tasks, records or sessions, and
    ``cost`` is C = w_E E + w_T tau F (Wh). :meth:`as_row` gives the plain dictionary that
    CSV and JSON outputs write (its keys are the field names, in this order)."""

    scenario: str
    seed: int
    robots: int
    horizon_min: float
    generated: int
    carried: int  # open at the snapshot a resumed run started from
    completed: int
    dropped: int
    completion_pct: float
    # no allocator completes a task that arrives less than its service time before the end
    ceiling_pct: float
    completion_pct_by_priority: Mapping[str, float]  # priority level ("1".."K") -> percent
    emergent: int
    # over the alarms that are decided: served, dropped, or open past their deadline
    emergent_on_time_pct: float
    energy_wh: float
    charged_wh: float
    charges: int
    robots_charged: int
    mean_wait_min: float
    never_started: int
    completion_min: float  # mean arrival-to-completion time F of the completed tasks
    # every task to its completion or drop, or to the end if open
    time_in_system_min: float
    cost: float
    distance_m: float
    mean_queue: tuple[float, ...]  # time-averaged Q_1..Q_K (tasks)
    mean_backlog: float  # time-averaged B (tasks waiting or in service)
    mean_deficit_wh: float  # mean D over the closed slots
    open_waiting: int
    open_in_system: int
    utilization: float  # busy robot-seconds over robot-seconds of the span (0..1)
    makespan_min: float  # last completion, from the run's start
    decisions: int
    faults: int
    preempted: int
    events: int  # trace records folded

    def as_row(self) -> dict[str, Any]:
        """The plain dictionary of CSV and JSON outputs (``completion_pct_by_priority`` a dict,
        ``mean_queue`` a list), keys in field order."""
        row = {name: getattr(self, name) for name in _FIELD_NAMES}
        row["completion_pct_by_priority"] = dict(self.completion_pct_by_priority)
        row["mean_queue"] = list(self.mean_queue)
        return row

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> RunMetrics:
        """The metrics from :meth:`as_row`'s dictionary (keys it does not know are ignored)."""
        values = {name: row[name] for name in _FIELD_NAMES}
        values["completion_pct_by_priority"] = dict(values["completion_pct_by_priority"])
        values["mean_queue"] = tuple(values["mean_queue"])
        return cls(**values)


_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in fields(RunMetrics))


@dataclass(slots=True)
class _OpenTask:
    """What the fold keeps of a task until it is completed or dropped."""

    arrival_t: float
    priority: int
    emergent: bool
    deadline_t: float | None
    start_t: float | None  # its first inspection start (None: not started yet)


@dataclass(slots=True)
class _PriorityCount:
    generated: int = 0
    completed: int = 0


class MetricsFold(TraceFold):
    """Accumulates the metrics of one run, one record at a time."""

    def __init__(self) -> None:
        self.start: RunStart | None = None
        self.end_t: float | None = None
        self.tasks: dict[int, _OpenTask] = {}  # the open tasks by id
        self.by_priority: dict[int, _PriorityCount] = {}
        self.generated = self.completed = self.dropped = self.carried = 0
        self.emergent = self.emergent_on_time = self.emergent_resolved = 0
        self.energy = self.charged = self.distance = 0.0
        self.wait_sum = 0.0
        self.started = 0
        self._ready_t: list[float] = []  # arrival + service of each arrived task
        self.flow_sum = 0.0
        self.dropped_flow_sum = 0.0  # arrival to drop of the dropped tasks (s)
        self.makespan = 0.0
        self.decisions = self.faults = self.preempted = self.requeued = self.events = 0
        self._q: list[int] = []
        self._q_area: list[float] = []
        self._backlog = 0
        self._backlog_area = 0.0
        self._last_t = 0.0
        self._deficit: EnergyDeficit | None = None
        self._deficit_sum = 0.0
        self._deficit_slots = 0
        self.busy = BusyTime()  # robot busy time: the rule of the robot table too
        self._start_t: float | None = None  # the run's start (None before run_start)
        self.charges: dict[int, int] = {}  # robot -> charging sessions started

    # queue time-averages: integrate the piecewise-constant counts between records
    def _advance(self, t: float) -> None:
        dt = t - self._last_t
        if dt > 0:
            if any(self._q):  # adding 0 * dt to every level changes no area
                self._q_area = [a + n * dt for a, n in zip(self._q_area, self._q, strict=True)]
            self._backlog_area += self._backlog * dt
            self._last_t = t
        d = self._deficit
        if d is not None:
            target = int(t // d.slot_s)
            if d.slot < target:  # else no slot closes (the common case, without a call)
                self._close_slots(target)

    # slots closed one by one at most this many times per record; the empty ones after
    # them are summed in closed form (no loop runs once per slot of a long quiet span)
    _SLOTS_ONE_BY_ONE = 64

    def _close_slots(self, target: int) -> None:
        d = self._deficit
        assert d is not None
        for _ in range(self._SLOTS_ONE_BY_ONE):
            if d.slot >= target:
                return
            self._deficit_sum += d.value((d.slot + 1) * d.slot_s)
            self._deficit_slots += 1
        m = target - d.slot
        if m <= 0:
            return
        # no energy is pending now: slot j of the m empty ones closes at max(D - j*budget, 0)
        start, budget = d.value(d.slot * d.slot_s), d.budget
        n = m if budget <= 0 else min(m, math.floor(start / budget))
        self._deficit_sum += n * start - budget * n * (n + 1) / 2.0
        self._deficit_slots += m
        d.value(target * d.slot_s)

    def _energy(self, t: float, wh: float) -> None:
        self.energy += wh
        if self._deficit is not None:
            self._deficit.add(t, wh)

    def feed(self, ev: TraceEvent) -> None:
        """Fold one record in (one handler per record kind, found by its type)."""
        self.events += 1
        if ev.t > self._last_t:
            # at or before the last record's time nothing accrues and no slot closes: every
            # _advance leaves the deficit in the slot of _last_t or a later one
            self._advance(ev.t)
        handler = _HANDLERS.get(type(ev))
        if handler is None and type(ev) not in _HANDLERS:  # a subclass of a record kind
            handler = self.handler_of(type(ev))
        if handler is not None:  # None: no metric reads it (sync)
            handler(self, ev)

    def _on_leg_start(self, ev: LegStart) -> None:
        self.busy.start(ev.robot, ev.t)

    def _on_inspect_start(self, ev: InspectStart) -> None:
        self.busy.start(ev.robot, ev.t)
        info = self.tasks[ev.task]
        if info.start_t is None:
            info.start_t = ev.t
            self.started += 1
            self.wait_sum += ev.t - info.arrival_t

    def _on_charge_start(self, ev: ChargeStart) -> None:
        self.busy.start(ev.robot, ev.t)
        self.charges[ev.robot] = self.charges.get(ev.robot, 0) + 1

    def _on_leg_end(self, ev: LegEnd) -> None:
        self.busy.end(ev.robot, ev.t, self._start_t)
        self._energy(ev.t, ev.energy_wh)
        self.distance += ev.distance_m

    def _on_inspect_end(self, ev: InspectEnd) -> None:
        self.busy.end(ev.robot, ev.t, self._start_t)
        self._energy(ev.t, ev.energy_wh)
        if ev.completed:
            task = self.tasks.pop(ev.task)
            self.completed += 1
            self.by_priority[task.priority].completed += 1
            self.flow_sum += ev.t - task.arrival_t
            self.makespan = max(self.makespan, ev.t)
            self._backlog -= 1
            self.emergent_resolved += int(task.emergent)
            if task.emergent and (task.deadline_t is None or ev.t <= task.deadline_t):
                self.emergent_on_time += 1

    def _on_charge_end(self, ev: ChargeEnd) -> None:
        self.busy.end(ev.robot, ev.t, self._start_t)
        self.charged += ev.energy_in_wh

    def _on_task_arrived(self, ev: TaskArrived) -> None:
        self.generated += 1
        self._ready_t.append(ev.t + ev.service_s)
        self.tasks[ev.task] = _OpenTask(ev.t, ev.priority, ev.emergent, ev.deadline_t, None)
        self._priority(ev.priority).generated += 1
        self.emergent += int(ev.emergent)
        self._q[ev.priority - 1] += 1
        self._backlog += 1

    def _on_task_carried(self, ev: TaskCarried) -> None:
        """Open at the snapshot a resumed run started from."""
        self.carried += 1
        self.generated += 1
        self.tasks[ev.task] = _OpenTask(
            ev.arrival_t, ev.priority, ev.emergent, ev.deadline_t, ev.start_t
        )
        self._priority(ev.priority).generated += 1
        self.emergent += int(ev.emergent)
        self._q[ev.priority - 1] += int(ev.state == "waiting")
        self._backlog += 1
        if ev.start_t is not None:  # its wait happened before the resumed run: count it
            self.started += 1
            self.wait_sum += ev.start_t - ev.arrival_t

    def _priority(self, level: int) -> _PriorityCount:
        count = self.by_priority.get(level)
        if count is None:
            count = self.by_priority[level] = _PriorityCount()
        return count

    def _on_assigned(self, ev: Assigned) -> None:
        self._q[self.tasks[ev.task].priority - 1] -= 1

    def _on_requeued(self, ev: Requeued) -> None:
        self._q[self.tasks[ev.task].priority - 1] += 1

    def _on_idle_end(self, ev: IdleEnd) -> None:
        self._energy(ev.t, ev.energy_wh)

    def _on_dropped(self, ev: Dropped) -> None:
        task = self.tasks.pop(ev.task)
        self.dropped += 1
        self.dropped_flow_sum += ev.t - task.arrival_t
        self.emergent_resolved += int(task.emergent)
        self._q[task.priority - 1] -= 1
        self._backlog -= 1

    def _on_decided(self, ev: Decided) -> None:
        self.decisions += 1

    def _on_fault(self, ev: Fault) -> None:
        self.faults += 1

    def _on_preempted(self, ev: Preempted) -> None:
        self.preempted += 1

    def _on_run_start(self, ev: RunStart) -> None:
        self.start = ev
        self._start_t = ev.t
        self._q = [0] * ev.levels
        self._q_area = [0.0] * ev.levels
        self._deficit = EnergyDeficit(ev.budget_wh_per_slot, ev.slot_s)
        self._deficit.slot = int(ev.t // ev.slot_s)  # a resumed run starts mid-horizon
        self._last_t = ev.t

    def _on_run_end(self, ev: RunEnd) -> None:
        self.end_t = ev.t

    def result(self, end_t: float | None = None) -> RunMetrics:
        """The metrics so far (see METRIC_LABELS for the headline ones). ``end_t``: where an
        unfinished run stands now (default: its run_end, else its last record)."""
        s = self.start
        if s is None:
            raise ValueError("trace has no run_start record")
        end = self.end_t if self.end_t is not None else max(self._last_t, end_t or 0.0)
        self._advance(end)
        span = end - s.t
        flow_min = self.flow_sum / 60.0
        open_waiting = sum(self._q)
        return RunMetrics(
            scenario=s.scenario,
            seed=s.seed,
            robots=s.robots,
            horizon_min=span / 60.0,
            generated=self.generated,
            carried=self.carried,
            completed=self.completed,
            dropped=self.dropped,
            completion_pct=pct(self.completed, self.generated),
            # no allocator completes a task that arrives less than its service time before
            # the end, even with a robot standing at its point (tasks carried into a resumed
            # run count as completable)
            ceiling_pct=pct(
                self.carried + sum(1 for x in self._ready_t if x <= end), self.generated
            ),
            completion_pct_by_priority={
                str(k): pct(v.completed, v.generated) for k, v in sorted(self.by_priority.items())
            },
            emergent=self.emergent,
            # over the alarms that are decided: served, dropped, or open past their deadline
            # (an open alarm still within its deadline may yet be on time)
            emergent_on_time_pct=pct(
                self.emergent_on_time,
                self.emergent_resolved
                + sum(
                    1
                    for v in self.tasks.values()
                    if v.emergent and v.deadline_t is not None and v.deadline_t <= end
                ),
            ),
            energy_wh=self.energy,
            charged_wh=self.charged,
            charges=sum(self.charges.values()),
            robots_charged=len(self.charges),
            mean_wait_min=self.wait_sum / self.started / 60.0 if self.started else 0.0,
            never_started=self.generated - self.started,
            completion_min=flow_min / self.completed if self.completed else 0.0,
            # every task, started or not: to its completion or drop, or to the end if open (an
            # allocator that leaves tasks unstarted gets no credit for their missing waits)
            time_in_system_min=(
                self.flow_sum
                + self.dropped_flow_sum
                + sum(end - v.arrival_t for v in self.tasks.values())
            )
            / self.generated
            / 60.0
            if self.generated
            else 0.0,
            cost=s.w_energy * self.energy + s.w_time * s.time_weight_wh_per_min * flow_min,
            distance_m=self.distance,
            mean_queue=tuple(a / span if span else 0.0 for a in self._q_area),
            mean_backlog=self._backlog_area / span if span else 0.0,
            mean_deficit_wh=self._deficit_sum / self._deficit_slots if self._deficit_slots else 0.0,
            open_waiting=open_waiting,
            open_in_system=self._backlog,
            utilization=self.busy.total_s / (span * s.robots) if span else 0.0,
            makespan_min=max(self.makespan - s.t, 0.0) / 60.0,
            decisions=self.decisions,
            faults=self.faults,
            preempted=self.preempted,
            events=self.events,
        )


_HANDLERS = MetricsFold._handlers  # read once per record: a module global is the quickest


def pct(part: int, whole: int) -> float:
    """Percentage, 100 when there is nothing to count (nothing generated, nothing missed)."""
    return 100.0 * part / whole if whole else 100.0


def compute_metrics(events: Iterable[TraceEvent], end_t: float | None = None) -> RunMetrics:
    """Metrics of a whole trace (``end_t``: the current time of an unfinished run)."""
    fold = MetricsFold()
    for ev in events:
        fold.feed(ev)
    return fold.result(end_t)
