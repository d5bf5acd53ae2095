"""One row per task and one row per robot of a run, as CSV (``--tasks-csv``, ``--robots-csv``).

Like the metrics, the tables are a pure function of the trace (docs/ARCHITECTURE.md habit 6):
:class:`RunTables` folds the records one at a time (a recorder listener, so a long run needs
no kept trace). Times are simulated seconds from t = 0, energy in Wh, distance in metres.

- tasks: ``task, point, kind, priority, emergent, arrival_s, deadline_s, start_s, end_s,
  robot, waiting_s, preemptions, outcome``; ``start_s`` is the start of the first inspection,
  ``end_s`` the completion or drop, ``robot`` the one that completed it (else the last one
  assigned), ``waiting_s`` = start - arrival, ``outcome`` one of completed, dropped,
  in_service (started, not finished at the horizon) or waiting. An empty cell is a value
  that does not exist (a task never started has no start).
- robots: ``robot, distance_m, energy_wh, charged_wh, charges, faults, tasks_completed,
  busy_s, utilisation``; energy is what the robot used (moving, inspecting, idle), busy time
  is travel, service and charging as in the run's ``utilization`` metric (the mean of the
  robots' ``utilisation``).

Files are written whole or not at all: to a temporary file beside the target, then renamed
over it, so a reader never sees half a table and a failed run leaves an old file intact.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from desim.atomic import replacing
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
    Preempted,
    RunEnd,
    RunStart,
    TaskArrived,
    TaskCarried,
    TraceEvent,
)

__all__ = ["ROBOT_FIELDS", "TASK_FIELDS", "RunTables", "check_writable", "write_csv"]

TASK_FIELDS = (
    "task",
    "point",
    "kind",
    "priority",
    "emergent",
    "arrival_s",
    "deadline_s",
    "start_s",
    "end_s",
    "robot",
    "waiting_s",
    "preemptions",
    "outcome",
)
ROBOT_FIELDS = (
    "robot",
    "distance_m",
    "energy_wh",
    "charged_wh",
    "charges",
    "faults",
    "tasks_completed",
    "busy_s",
    "utilisation",
)


class RunTables:
    """Folds a run's records into its task and robot tables (feed every record in order)."""

    def __init__(self) -> None:
        self.start: RunStart | None = None
        self.end_t: float | None = None
        self.last_t = 0.0
        self.tasks: dict[int, dict[str, Any]] = {}
        self.robots: dict[int, dict[str, Any]] = {}
        self._busy_since: dict[int, float] = {}

    def _robot(self, robot: int) -> dict[str, Any]:
        if robot not in self.robots:
            self.robots[robot] = {
                "robot": robot,
                "distance_m": 0.0,
                "energy_wh": 0.0,
                "charged_wh": 0.0,
                "charges": 0,
                "faults": 0,
                "tasks_completed": 0,
                "busy_s": 0.0,
            }
        return self.robots[robot]

    def _task(self, task: int, **fields: Any) -> dict[str, Any]:
        row: dict[str, Any] = dict.fromkeys(TASK_FIELDS)
        row.update(task=task, preemptions=0, outcome="waiting", **fields)
        self.tasks[task] = row
        return row

    def feed(self, ev: TraceEvent) -> None:  # noqa: C901 - one branch per record kind reads best
        self.last_t = max(self.last_t, ev.t)
        if isinstance(ev, LegStart | InspectStart | ChargeStart):
            self._busy_since[ev.robot] = ev.t
        elif isinstance(ev, LegEnd | InspectEnd | ChargeEnd):
            # the same rule as the utilization metric: an activity already running when a
            # resumed run started counts from that start
            start = self.start.t if self.start is not None else ev.t
            self._robot(ev.robot)["busy_s"] += ev.t - self._busy_since.pop(ev.robot, start)
        if isinstance(ev, RunStart):
            self.start = ev
            for r in range(ev.robots):
                self._robot(r)
        elif isinstance(ev, TaskArrived):
            self._task(
                ev.task,
                point=ev.point,
                kind=ev.task_kind,
                priority=ev.priority,
                emergent=ev.emergent,
                arrival_s=ev.t,
                deadline_s=ev.deadline_t,
            )
        elif isinstance(ev, TaskCarried):  # open at the snapshot a resumed run started from
            row = self._task(
                ev.task,
                priority=ev.priority,
                emergent=ev.emergent,
                arrival_s=ev.arrival_t,
                deadline_s=ev.deadline_t,
                start_s=ev.start_t,
            )
            if ev.start_t is not None:
                row["outcome"] = "in_service"
        elif isinstance(ev, Assigned):
            self.tasks[ev.task]["robot"] = ev.robot
        elif isinstance(ev, InspectStart):
            row = self.tasks[ev.task]
            row["robot"] = ev.robot
            row["outcome"] = "in_service"
            if row["start_s"] is None:
                row["start_s"] = ev.t
        elif isinstance(ev, InspectEnd):
            self._robot(ev.robot)["energy_wh"] += ev.energy_wh
            if ev.completed:
                row = self.tasks[ev.task]
                row.update(end_s=ev.t, robot=ev.robot, outcome="completed")
                self._robot(ev.robot)["tasks_completed"] += 1
        elif isinstance(ev, Preempted):
            self.tasks[ev.task]["preemptions"] += 1
        elif isinstance(ev, LegEnd):
            robot = self._robot(ev.robot)
            robot["energy_wh"] += ev.energy_wh
            robot["distance_m"] += ev.distance_m
        elif isinstance(ev, IdleEnd):
            self._robot(ev.robot)["energy_wh"] += ev.energy_wh
        elif isinstance(ev, ChargeStart):
            self._robot(ev.robot)["charges"] += 1
        elif isinstance(ev, ChargeEnd):
            self._robot(ev.robot)["charged_wh"] += ev.energy_in_wh
        elif isinstance(ev, Fault):
            self._robot(ev.robot)["faults"] += 1
        elif isinstance(ev, Dropped):
            self.tasks[ev.task].update(end_s=ev.t, outcome="dropped")
        elif isinstance(ev, RunEnd):
            self.end_t = ev.t

    def task_rows(self) -> list[dict[str, Any]]:
        """One row per task, by task id."""
        rows = []
        for task in sorted(self.tasks):
            row = dict(self.tasks[task])
            if row["start_s"] is not None and row["arrival_s"] is not None:
                row["waiting_s"] = row["start_s"] - row["arrival_s"]
            rows.append(row)
        return rows

    def robot_rows(self) -> list[dict[str, Any]]:
        """One row per robot, by robot id; ``utilisation`` = busy time / run length."""
        begin = self.start.t if self.start is not None else 0.0
        end = self.end_t if self.end_t is not None else self.last_t
        span = end - begin
        rows = []
        for robot in sorted(self.robots):
            row = dict(self.robots[robot])
            row["utilisation"] = row["busy_s"] / span if span > 0 else 0.0
            rows.append(row)
        return rows


def _cell(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, float):
        return round(value, 6)
    return value


def check_writable(path: str, option: str) -> None:
    """Raise ValueError naming ``option`` unless ``path`` can be written (its folder exists
    and is writable, and it is not a folder): checked before a run spends its time."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    if target.is_dir():
        raise ValueError(f"{option}: '{path}' is a folder, not a file")
    if not folder.is_dir():
        raise ValueError(f"{option}: cannot write '{path}' (no folder '{folder}')")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"{option}: cannot write '{path}' (folder '{folder}' is not writable)")


def write_csv(path: str | Path, rows: Iterable[dict[str, Any]], fields: Sequence[str]) -> None:
    """Write ``rows`` as CSV with a header, atomically (:func:`desim.atomic.replacing`)."""
    with replacing(path, newline="", fsync=True) as fh:
        writer = csv.DictWriter(fh, fieldnames=list(fields), lineterminator="\n")
        writer.writeheader()
        for row in rows:
            writer.writerow({name: _cell(row.get(name)) for name in fields})
