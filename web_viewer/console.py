"""The operator's console, as plain data and text: no viser (docs/ARCHITECTURE.md habit 13).

:mod:`web_viewer.panel` shows what these functions return; the tests check them without a
browser. Times are simulated seconds, shown everywhere as ``h:mm:ss`` (:func:`format_clock`);
speeds are simulated seconds per wall second.

- :func:`fleet_rows` / :func:`fleet_markdown`: one row per robot (id, status, battery, task,
  ETA: when it will next be free, from the fleet manager's estimates);
- :func:`legend_html`: what the colours of robots, tasks and equipment mean;
- :class:`EventLog`: a ring buffer of the latest events, from the trace and from the operator;
- :class:`AlarmBook`: the open and recent alarms, each with its point, age, deadline,
  assigned robot and whether the operator has acknowledged it;
- :class:`SpeedGauge` and :func:`speed_line`: the plant's real speed beside the requested one,
  with a warning when the plant falls behind;
- :func:`summary_markdown`: the metrics table of a run that has ended;
- :func:`save_trace`: a trace written atomically, never over an existing file.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
import threading
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from desim.metrics import RunMetrics
from desim.records import Status
from desim.report import markdown_table, metric_rows, twin_rows
from desim.trace import (
    Assigned,
    ChargeStart,
    Dropped,
    Fault,
    InspectEnd,
    Preempted,
    Repaired,
    RunEnd,
    Sync,
    TaskArrived,
    TraceEvent,
    canonical_line,
)

from .frames import ALARM_COLOR, LATE_COLOR, ROBOT_COLORS, Frame, TaskFrame, task_color
from .layout import BLOCK_STYLES

__all__ = [
    "AlarmBook",
    "AlarmRow",
    "EventLog",
    "SpeedGauge",
    "event_line",
    "fleet_markdown",
    "fleet_rows",
    "format_clock",
    "legend_html",
    "parse_clock",
    "save_trace",
    "speed_line",
    "summary_markdown",
    "trace_file_name",
    "twin_markdown",
    "replay_log_lines",
    "alarms_markdown",
    "legend_entries",
]

#: The plant is "behind" below this share of the requested speed.
BEHIND_FRACTION = 0.8


# ---------------------------------------------------------------------- time
def format_clock(t: float) -> str:
    """``h:mm:ss`` of simulated seconds (a negative time gets a minus sign)."""
    if not math.isfinite(t):
        return "–"
    sign = "-" if t < 0 else ""
    s = int(abs(t))
    return f"{sign}{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


_CLOCK = re.compile(r"^\s*(?:(\d+):)?(\d{1,2}):(\d{1,2})\s*$")


def parse_clock(text: str) -> float:
    """Seconds of ``h:mm:ss`` or ``m:ss`` (ValueError otherwise)."""
    found = _CLOCK.match(text)
    if not found:
        raise ValueError(f"'{text}' is not a time h:mm:ss")
    h, m, s = (int(g) if g else 0 for g in found.groups())
    if m >= 60 or s >= 60:
        raise ValueError(f"'{text}': minutes and seconds run 0..59")
    return float(3600 * h + 60 * m + s)


# ---------------------------------------------------------------------- fleet table
@dataclass(frozen=True, slots=True)
class FleetRow:
    robot: str
    status: str
    battery: str
    task: str
    eta: str


def fleet_rows(frame: Frame, point_labels: Sequence[str]) -> list[FleetRow]:
    """One row per robot of ``frame``: ``r3``, its status, battery in %, its task (``t12 at
    p17 valve``) and ETA (h:mm:ss, when it will next be free; "–" unknown, "now" idle)."""
    points = {t.id: t.point for t in frame.tasks}
    rows = []
    for r in frame.robots:
        if r.task is None:
            task = "–"
        elif r.task in points and 0 <= points[r.task] < len(point_labels):
            task = f"t{r.task} at {point_labels[points[r.task]]}"
        else:
            task = f"t{r.task}"
        if r.eta_t is None:
            eta = "–"
        elif r.status == Status.IDLE.value or r.eta_t <= frame.t:
            eta = "now"
        else:
            eta = format_clock(r.eta_t)
        battery = f"{100.0 * min(max(r.battery_frac, 0.0), 1.0):.0f} %"
        rows.append(FleetRow(f"r{r.id}", r.status.replace("_", " "), battery, task, eta))
    return rows


def fleet_markdown(rows: Sequence[FleetRow]) -> str:
    """The fleet table as Markdown, one row per robot."""
    head = "| robot | status | battery | task | ETA |\n|---|---|---|---|---|\n"
    return head + "\n".join(
        f"| {r.robot} | {r.status} | {r.battery} | {r.task} | {r.eta} |" for r in rows
    )


# ---------------------------------------------------------------------- legend
def _swatch(rgb: tuple[int, int, int], text: str) -> str:
    r, g, b = rgb
    return (
        f'<span style="display:inline-block;margin:1px 8px 1px 0;white-space:nowrap">'
        f'<span style="display:inline-block;width:0.9em;height:0.9em;margin-right:4px;'
        f'vertical-align:-0.1em;border-radius:2px;background:rgb({r},{g},{b})"></span>'
        f"{text}</span>"
    )


def legend_entries(levels: int) -> dict[str, list[tuple[tuple[int, int, int], str]]]:
    """The legend's three groups: robots by status, tasks by priority and state, equipment."""
    from .frames import TaskFrame

    def task(priority: int, emergent: bool = False, state: str = "waiting", late: bool = False):
        return task_color(TaskFrame(0, 0, 0.0, 0.0, priority, emergent, state, late, None), levels)

    robots = [(rgb, status.replace("_", " ")) for status, rgb in ROBOT_COLORS.items()]
    routine = max(levels - 1, 1)
    tasks = [(task(k), f"routine priority {k}") for k in range(1, routine + 1)]
    tasks += [
        (ALARM_COLOR, "alarm (pulses)"),
        (task(1, state="assigned"), "assigned (darker)"),
        (task(1, state="in_service"), "in service (darkest)"),
        (LATE_COLOR, "late"),
    ]
    equipment = [(style.color, style.label.replace("_", " ")) for style in BLOCK_STYLES.values()]
    equipment.append(((20, 160, 170), "inspection point"))
    equipment.append(((250, 210, 40), "dock"))
    equipment.append(((120, 205, 255), "twin ghost"))
    return {"robots": robots, "tasks": tasks, "station": equipment}


def legend_html(levels: int) -> str:
    """The legend as HTML swatches (three groups)."""
    parts = []
    for group, entries in legend_entries(levels).items():
        swatches = "".join(_swatch(rgb, text) for rgb, text in entries)
        parts.append(f'<div style="font-size:0.85em;margin-bottom:4px"><b>{group}</b><br>'
                     f"{swatches}</div>")  # fmt: skip
    return "".join(parts)


# ---------------------------------------------------------------------- event log
def event_line(ev: TraceEvent, point_labels: Sequence[str]) -> str | None:
    """The log line of a trace record worth telling an operator (None for the others)."""

    def point(p: int) -> str:
        return point_labels[p] if 0 <= p < len(point_labels) else f"p{p}"

    if isinstance(ev, TaskArrived):
        what = "alarm" if ev.emergent else f"{ev.task_kind.replace('_', ' ')}"
        return f"t{ev.task} {what} at {point(ev.point)}"
    if isinstance(ev, Assigned):
        return f"r{ev.robot} takes t{ev.task}"
    if isinstance(ev, InspectEnd) and ev.completed:
        return f"r{ev.robot} completes t{ev.task}"
    if isinstance(ev, Preempted):
        return f"r{ev.robot} leaves t{ev.task} for alarm t{ev.by_task}"
    if isinstance(ev, ChargeStart):
        return f"r{ev.robot} charging at dock {ev.dock}"
    if isinstance(ev, Fault):
        return f"r{ev.robot} fault ({ev.cause.replace('_', ' ')}) until {format_clock(ev.repair_end_t)}"
    if isinstance(ev, Repaired):
        return f"r{ev.robot} repaired"
    if isinstance(ev, Dropped):
        return f"t{ev.task} dropped"
    if isinstance(ev, Sync) and ev.lost:
        return "twin sync lost"
    if isinstance(ev, RunEnd):
        return "run ended"
    return None


def replay_log_lines(
    events: Iterable[TraceEvent], point_labels: Sequence[str]
) -> list[tuple[float, str]]:
    """Every log line of a recorded run, in order: ``(t, text)``."""
    out = []
    for ev in events:
        text = event_line(ev, point_labels)
        if text is not None:
            out.append((ev.t, text))
    return out


class EventLog:
    """The latest ``size`` log lines ``(t, text)``, oldest first; safe to add to from any
    thread."""

    def __init__(self, size: int = 200):
        self._lines: deque[tuple[float, str]] = deque(maxlen=size)
        self._lock = threading.Lock()
        self.added = 0  # lines ever added (tells a reader whether anything changed)

    def add(self, t: float, text: str) -> None:
        """Add a line at simulated time ``t`` (s)."""
        with self._lock:
            self._lines.append((t, text))
            self.added += 1

    def feed(self, ev: TraceEvent, point_labels: Sequence[str]) -> None:
        """Add the line of a trace record, if it makes one."""
        text = event_line(ev, point_labels)
        if text is not None:
            self.add(ev.t, text)

    def clear(self) -> None:
        """Empty the log (a restart)."""
        with self._lock:
            self._lines.clear()
            self.added += 1

    def latest(self, n: int) -> list[tuple[float, str]]:
        """The last ``n`` lines, oldest first, as (t, text)."""
        with self._lock:
            return list(self._lines)[-n:] if n > 0 else []

    def __len__(self) -> int:
        return len(self._lines)

    def markdown(self, n: int = 12) -> str:
        """The newest ``n`` lines, newest first."""
        lines = self.latest(n)
        if not lines:
            return "*no events yet*"
        return "  \n".join(f"`{format_clock(t)}` {text}" for t, text in reversed(lines))


# ---------------------------------------------------------------------- outcomes
def outcome_text(outcome: str, end_t: float | None, deadline_t: float | None) -> str:
    """How a finished task ended: ``completed``, ``met (0:02:10 to spare)`` or ``late by
    0:01:05`` for a task with a deadline, ``dropped``; ``closed`` when the end is unknown."""
    if outcome == "completed" and deadline_t is not None and end_t is not None:
        if end_t <= deadline_t:
            return f"met ({format_clock(deadline_t - end_t)} to spare)"
        return f"late by {format_clock(end_t - deadline_t)}"
    return outcome


# ---------------------------------------------------------------------- tasks
#: The orders of the task table: the oldest first, or the most urgent first.
TASK_SORTS = ("age", "priority")


@dataclass(frozen=True, slots=True)
class TaskRow:
    """One open task of the task table: its point, kind, priority (``alarm`` for an
    emergent one), age (h:mm:ss since arrival), state (waiting, assigned, in service,
    preempted: waiting again after a preemption) and robot."""

    task: int
    point: str
    kind: str
    priority: str
    age: str
    state: str
    robot: str


@dataclass(frozen=True, slots=True)
class DoneRow:
    """One finished task of the history: arrival, end and outcome (see :func:`outcome_text`)."""

    task: int
    point: str
    kind: str
    priority: str
    arrived: str
    ended: str
    outcome: str


class TaskBook:
    """The open tasks seen in the frames and the finished ones, newest first, with their
    outcome. :meth:`feed` takes trace records (kinds, ends, preemptions), :meth:`update`
    frames: a task gone from a frame is finished, at the end its records name (else at the
    frame's time, outcome ``closed``). Safe to use from several threads."""

    def __init__(self, keep: int = 200):
        self._kinds: dict[int, str] = {}
        self._ends: dict[int, tuple[float, str]] = {}
        self._preempted: dict[int, list[float]] = {}
        self._open: dict[int, TaskFrame] = {}
        self._history: deque[tuple[TaskFrame, float, str]] = deque(maxlen=keep)
        self._lock = threading.Lock()

    def feed(self, ev: TraceEvent) -> None:
        """Note a task's kind when it arrives and how it ended."""
        with self._lock:
            if isinstance(ev, TaskArrived):
                self._kinds[ev.task] = "alarm" if ev.emergent else ev.task_kind.replace("_", " ")
            elif isinstance(ev, InspectEnd) and ev.completed:
                self._ends[ev.task] = (ev.t, "completed")
            elif isinstance(ev, Dropped):
                self._ends[ev.task] = (ev.t, "dropped")
            elif isinstance(ev, Preempted):
                self._preempted.setdefault(ev.task, []).append(ev.t)

    def end_of(self, task: int) -> tuple[float, str] | None:
        """When and how ``task`` ended, if its records said so."""
        with self._lock:
            return self._ends.get(task)

    def update(self, frame: Frame) -> list[int]:
        """Take the open tasks of ``frame``; the ids of the tasks finished since the last."""
        now = {t.id: t for t in frame.tasks}
        with self._lock:
            closed = sorted(set(self._open) - set(now))
            for tid in closed:
                task = self._open.pop(tid)
                end_t, outcome = self._ends.get(tid, (frame.t, "closed"))
                self._history.append((task, end_t, outcome))
            self._open.update(now)
        return closed

    def clear(self, records: bool = False) -> None:
        """Forget the open and finished tasks (``records``: what :meth:`feed` learnt too)."""
        with self._lock:
            self._open.clear()
            self._history.clear()
            if records:
                self._kinds.clear()
                self._ends.clear()
                self._preempted.clear()

    def _state(self, task: TaskFrame, t: float) -> str:
        if task.state == "waiting" and any(x <= t for x in self._preempted.get(task.id, ())):
            return "preempted"
        return task.state.replace("_", " ")

    def _kind(self, task: TaskFrame) -> str:
        return self._kinds.get(task.id, "alarm" if task.emergent else "routine")

    def open_rows(self, t: float, point_labels: Sequence[str], sort: str = "age") -> list[TaskRow]:
        """Every open task: the oldest first (``sort="age"``), or by priority, highest first,
        then the oldest (``"priority"``)."""
        with self._lock:
            tasks = list(self._open.values())
            if sort == "priority":
                tasks.sort(key=lambda k: (-k.priority, not k.emergent, k.arrival_t, k.id))
            else:
                tasks.sort(key=lambda k: (k.arrival_t, k.id))
            return [
                TaskRow(
                    k.id,
                    _point(k.point, point_labels),
                    self._kind(k),
                    "alarm" if k.emergent else str(k.priority),
                    format_clock(max(t - k.arrival_t, 0.0)),
                    self._state(k, t),
                    "–" if k.robot is None else f"r{k.robot}",
                )
                for k in tasks
            ]

    def done_rows(self, point_labels: Sequence[str], n: int = 50) -> list[DoneRow]:
        """The latest ``n`` finished tasks, newest first."""
        with self._lock:
            items = list(self._history)[-n:] if n > 0 else []
            return [
                DoneRow(
                    k.id,
                    _point(k.point, point_labels),
                    self._kind(k),
                    "alarm" if k.emergent else str(k.priority),
                    format_clock(k.arrival_t),
                    format_clock(end_t),
                    outcome_text(outcome, end_t, k.deadline_t),
                )
                for k, end_t, outcome in reversed(items)
            ]

    def counts(self) -> tuple[int, int]:
        """Open tasks now, finished tasks kept."""
        with self._lock:
            return len(self._open), len(self._history)


def _point(point: int, point_labels: Sequence[str]) -> str:
    return point_labels[point] if 0 <= point < len(point_labels) else f"p{point}"


def tasks_markdown(rows: Sequence[TaskRow], limit: int = 30) -> str:
    """The open-task table (its first ``limit`` rows, and how many more there are)."""
    if not rows:
        return "*no open tasks*"
    head = (
        "| task | point | kind | priority | age | state | robot |\n|---|---|---|---|---|---|---|\n"
    )
    body = "\n".join(
        f"| t{r.task} | {r.point} | {r.kind} | {r.priority} | {r.age} | {r.state} | {r.robot} |"
        for r in rows[:limit]
    )
    more = f"\n\n*{len(rows) - limit} more*" if len(rows) > limit else ""
    return head + body + more


def history_markdown(rows: Sequence[DoneRow]) -> str:
    """The finished tasks, newest first, with their outcome."""
    if not rows:
        return "*no finished tasks yet*"
    head = "| task | point | kind | priority | arrived | ended | outcome |\n|---|---|---|---|---|---|---|\n"
    return head + "\n".join(
        f"| t{r.task} | {r.point} | {r.kind} | {r.priority} | {r.arrived} | {r.ended} | "
        f"{r.outcome} |"
        for r in rows
    )


# ---------------------------------------------------------------------- alarms
@dataclass(frozen=True, slots=True)
class AlarmRow:
    task: int
    point: str
    age: str
    deadline: str
    robot: str
    state: str
    acknowledged: bool


@dataclass(frozen=True, slots=True)
class ClosedAlarmRow:
    """A closed alarm: its point, when it ended, its outcome (met by / late by / dropped),
    the robot that served it and whether it was acknowledged."""

    task: int
    point: str
    ended: str
    outcome: str
    robot: str
    acknowledged: bool


class AlarmBook:
    """Alarms seen in the frames: the open ones, and the latest ``keep_closed`` closed ones
    (done or dropped) apart with their outcome; an acknowledged alarm stays acknowledged."""

    def __init__(self, keep_closed: int = 3):
        self.keep_closed = keep_closed
        self._open: dict[int, Any] = {}  # task id -> last TaskFrame
        self._closed: deque[tuple[Any, float, str]] = deque(maxlen=keep_closed)
        self._acked: set[int] = set()
        self._lock = threading.Lock()

    def update(self, frame: Frame, ends: Any = None) -> list[int]:
        """Take the alarms of ``frame``; the ids of the alarms that closed since the last.
        ``ends(task)``: when and how a task ended, ``(t, outcome)`` or None (e.g.
        :meth:`TaskBook.end_of`); else it closed at the frame's time, outcome unknown."""
        now = {t.id: t for t in frame.tasks if t.emergent}
        with self._lock:
            closed = sorted(set(self._open) - set(now))
            for tid in closed:
                end = ends(tid) if ends is not None else None
                end_t, outcome = end if end is not None else (frame.t, "closed")
                self._closed.append((self._open.pop(tid), end_t, outcome))
            self._open.update(now)
        return closed

    def acknowledge(self, task: int) -> bool:
        """Mark alarm ``task`` acknowledged; False if no such open alarm or already done."""
        with self._lock:
            if task not in self._open or task in self._acked:
                return False
            self._acked.add(task)
            return True

    def is_acknowledged(self, task: int) -> bool:
        """Whether the operator has acknowledged the alarm of ``task``."""
        return task in self._acked

    def unacknowledged(self) -> list[int]:
        """Open alarms the operator has not acknowledged, oldest first."""
        with self._lock:
            return sorted(tid for tid in self._open if tid not in self._acked)

    def clear(self) -> None:
        """Forget every alarm (a restart)."""
        with self._lock:
            self._open.clear()
            self._closed.clear()
            self._acked.clear()

    def rows(self, t: float, point_labels: Sequence[str]) -> list[AlarmRow]:
        """The open alarms, oldest first."""
        with self._lock:
            items = sorted(self._open.values(), key=lambda k: k.id)
            acked = set(self._acked)
        rows = []
        for k in items:
            if k.deadline_t is None:
                deadline = "–"
            elif t > k.deadline_t:
                deadline = f"{format_clock(k.deadline_t)} (late {format_clock(t - k.deadline_t)})"
            else:
                deadline = format_clock(k.deadline_t)
            rows.append(
                AlarmRow(
                    k.id,
                    _point(k.point, point_labels),
                    format_clock(max(t - k.arrival_t, 0.0)),
                    deadline,
                    "–" if k.robot is None else f"r{k.robot}",
                    k.state.replace("_", " "),
                    k.id in acked,
                )
            )
        return rows

    def closed_rows(self, point_labels: Sequence[str]) -> list[ClosedAlarmRow]:
        """The latest closed alarms, newest first, with their outcome."""
        with self._lock:
            items = list(reversed(self._closed))
            acked = set(self._acked)
        return [
            ClosedAlarmRow(
                k.id,
                _point(k.point, point_labels),
                format_clock(end_t),
                outcome_text(outcome, end_t, k.deadline_t),
                "–" if k.robot is None else f"r{k.robot}",
                k.id in acked,
            )
            for k, end_t, outcome in items
        ]


def alarms_markdown(rows: Sequence[AlarmRow], closed: Sequence[ClosedAlarmRow] = ()) -> str:
    """The open alarms' table, then the latest closed ones with their outcome."""
    if not rows:
        text = "*no open alarms*"
    else:
        head = "| alarm | point | age | deadline | robot | ack |\n|---|---|---|---|---|---|\n"
        text = head + "\n".join(
            f"| t{r.task} | {r.point} | {r.age} | {r.deadline} | {r.robot} | "
            f"{'✓' if r.acknowledged else '**no**'} |"
            for r in rows
        )
    if closed:
        head = "| closed | point | ended | outcome | robot | ack |\n|---|---|---|---|---|---|\n"
        text += (
            "\n\n"
            + head
            + "\n".join(
                f"| t{r.task} | {r.point} | {r.ended} | {r.outcome} | {r.robot} | "
                f"{'✓' if r.acknowledged else '–'} |"
                for r in closed
            )
        )
    return text


# ---------------------------------------------------------------------- speed
class SpeedGauge:
    """The plant's real speed: simulated seconds gone by per wall second over the last
    ``window_s`` wall seconds (samples ``(wall, sim)`` from :meth:`add`)."""

    def __init__(self, window_s: float = 3.0):
        self.window_s = window_s
        self._samples: deque[tuple[float, float]] = deque()

    def add(self, wall: float, sim: float) -> None:
        """Add a sample: wall-clock and simulated time (s); a clock that ran back starts over."""
        if self._samples and sim < self._samples[-1][1]:  # a restart: start over
            self._samples.clear()
        self._samples.append((wall, sim))
        while len(self._samples) > 2 and wall - self._samples[1][0] >= self.window_s:
            self._samples.popleft()

    def reset(self) -> None:
        """Forget the samples (after a pause or a speed change the old rate means nothing)."""
        self._samples.clear()

    def real(self) -> float | None:
        """Simulated seconds per wall second, or None with too short a window to tell."""
        if len(self._samples) < 2:
            return None
        (w0, s0), (w1, s1) = self._samples[0], self._samples[-1]
        if w1 - w0 < 0.5:
            return None
        return (s1 - s0) / (w1 - w0)


def speed_line(requested: float, real: float | None, state: str) -> tuple[str, bool]:
    """The clock's speed text and whether the plant is falling behind: ``60× asked, 25×
    real`` and a warning when running and below :data:`BEHIND_FRACTION` of the request."""
    if real is None or state != "running":
        return f"{requested:g}× asked", False
    behind = real < BEHIND_FRACTION * requested
    text = f"{requested:g}× asked, {real:.0f}× real"
    if behind:
        text += f" · ⚠ **the plant falls behind** ({100.0 * real / requested:.0f} % of asked)"
    return text, behind


# ---------------------------------------------------------------------- twin
def twin_markdown(twin: Any, frame: Frame, threshold_m: float) -> str:
    """The twin's link and drift: how it syncs, syncs received and lost, the age of the
    last one, and the ghosts beyond ``threshold_m`` (``twin``: a :class:`desim.twin.Twin`)."""
    spec, report = twin.spec, twin.report
    if spec.sync_s is None:
        link = "sync at every decision"
    else:
        link = f"sync every {format_clock(spec.sync_s)}"
    link += f", {100.0 * spec.sync_loss:.0f} % lost, latency {format_clock(spec.sync_latency_s)}"
    last = report.after_sync[-1][0] if report.after_sync else None
    age = "none yet" if last is None else f"{format_clock(max(frame.t - last, 0.0))} ago"
    worst = max((g.error_m for g in frame.ghosts), default=0.0)
    return (
        f"link: {link}  \n"
        f"syncs: {report.syncs} received, {report.lost} lost; last {age}  \n"
        f"drift: {len(frame.ghosts)} ghost(s) beyond {threshold_m:g} m, "
        f"largest gap {worst:.1f} m"
    )


# ---------------------------------------------------------------------- end of run
def summary_markdown(metrics: RunMetrics | None, twin: dict[str, Any] | None = None) -> str:
    """The metrics table of a finished run (the rows ``python -m desim.scenario`` prints,
    :mod:`desim.report`; none without metrics), and the twin's figures with their labels when
    given."""
    rows = metric_rows(metrics.as_row()) if metrics is not None else []
    rows += [(f"twin: {label}", value) for label, value in twin_rows(twin or {})]
    return markdown_table(rows)


def _pct(x: float, digits: int = 1) -> str:
    return f"{x:.{digits}f} %" if math.isfinite(x) else "n/a"


def headline_markdown(m: Any) -> str:
    """The headline figures of a run so far, one row (``m``: a
    :class:`web_viewer.frames.MetricsView`): completion rate over the tasks generated (n/a
    until a task has finished), alarms on time, mean wait, Q per level, B and D."""
    wait = f"{m.mean_wait_min:.1f} min" if math.isfinite(m.mean_wait_min) else "n/a"
    queues = " / ".join(str(q) for q in m.queue)
    return (
        "| completion | alarms on time | mean wait | Q (per level) | B | D |\n"
        "|---|---|---|---|---|---|\n"
        f"| **{_pct(m.completion_pct)}** ({m.completed}/{m.generated}) | "
        f"{_pct(m.emergent_on_time_pct)} | {wait} | {queues} | {m.backlog} | "
        f"{m.deficit_wh:.1f} Wh |"
    )


def trace_file_name(scenario: str, seed: int, policy: str) -> str:
    """The file name of a saved trace: scenario, seed and allocator, safe for any file system."""
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "-", f"{scenario}-s{seed}-{policy}")
    return f"{safe}.jsonl"


def _place(tmp: str, target: Path) -> None:
    """Put ``tmp`` at ``target`` unless ``target`` exists (FileExistsError then)."""
    try:
        os.link(tmp, target)  # atomic, and fails if target exists
    except FileExistsError:
        raise
    except OSError:  # a file system without hard links: claim the name, then replace it
        os.close(os.open(target, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        os.replace(tmp, target)
        os.close(os.open(tmp, os.O_CREAT | os.O_WRONLY))  # for the caller's unlink


def save_trace(events: Iterable[TraceEvent], directory: str | Path, name: str) -> Path:
    """Write ``events`` as a canonical JSONL trace to ``directory/name`` (made if missing)
    and return the path. Atomic: written to a temporary file in the same directory, then
    linked into place, so a reader sees the whole file or none. Never over an existing file:
    ``name-2.jsonl``, ``name-3.jsonl``, ... is taken instead."""
    folder = Path(directory)
    folder.mkdir(parents=True, exist_ok=True)
    stem, suffix = os.path.splitext(name)
    fd, tmp = tempfile.mkstemp(prefix=".saving-", suffix=suffix, dir=folder)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            for ev in events:
                fh.write(canonical_line(ev) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        for k in range(1, 10_000):
            target = folder / (name if k == 1 else f"{stem}-{k}{suffix}")
            try:
                _place(tmp, target)
            except FileExistsError:
                continue
            return target
        raise FileExistsError(f"{folder}: no free name for {name}")
    finally:
        os.unlink(tmp)
