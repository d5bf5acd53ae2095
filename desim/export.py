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
from desim.fold import BusyTime, TraceFold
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


class RunTables(TraceFold):
    """Folds a run's records into its task and robot tables (feed every record in order)."""

    def __init__(self) -> None:
        self.start: RunStart | None = None
        self.end_t: float | None = None
        self.last_t = 0.0
        self.tasks: dict[int, dict[str, Any]] = {}
        self.robots: dict[int, dict[str, Any]] = {}
        self.busy = BusyTime()  # the rule of the utilization metric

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

    def feed(self, ev: TraceEvent) -> None:
        """Fold one record in (its ``_on_<kind>`` handler, :class:`desim.fold.TraceFold`)."""
        self.last_t = max(self.last_t, ev.t)
        super().feed(ev)

    def _start_busy(self, ev: LegStart | InspectStart | ChargeStart) -> None:
        self.busy.start(ev.robot, ev.t)

    def _end_busy(self, ev: LegEnd | InspectEnd | ChargeEnd) -> None:
        start = self.start.t if self.start is not None else None
        self._robot(ev.robot)["busy_s"] += self.busy.end(ev.robot, ev.t, start)

    def _on_run_start(self, ev: RunStart) -> None:
        self.start = ev
        for r in range(ev.robots):
            self._robot(r)

    def _on_task_arrived(self, ev: TaskArrived) -> None:
        self._task(
            ev.task,
            point=ev.point,
            kind=ev.task_kind,
            priority=ev.priority,
            emergent=ev.emergent,
            arrival_s=ev.t,
            deadline_s=ev.deadline_t,
        )

    def _on_task_carried(self, ev: TaskCarried) -> None:
        """Open at the snapshot a resumed run started from."""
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

    def _on_assigned(self, ev: Assigned) -> None:
        self.tasks[ev.task]["robot"] = ev.robot

    def _on_leg_start(self, ev: LegStart) -> None:
        self._start_busy(ev)

    def _on_inspect_start(self, ev: InspectStart) -> None:
        self._start_busy(ev)
        row = self.tasks[ev.task]
        row["robot"] = ev.robot
        row["outcome"] = "in_service"
        if row["start_s"] is None:
            row["start_s"] = ev.t

    def _on_inspect_end(self, ev: InspectEnd) -> None:
        self._end_busy(ev)
        self._robot(ev.robot)["energy_wh"] += ev.energy_wh
        if ev.completed:
            row = self.tasks[ev.task]
            row.update(end_s=ev.t, robot=ev.robot, outcome="completed")
            self._robot(ev.robot)["tasks_completed"] += 1

    def _on_preempted(self, ev: Preempted) -> None:
        self.tasks[ev.task]["preemptions"] += 1

    def _on_leg_end(self, ev: LegEnd) -> None:
        self._end_busy(ev)
        robot = self._robot(ev.robot)
        robot["energy_wh"] += ev.energy_wh
        robot["distance_m"] += ev.distance_m

    def _on_idle_end(self, ev: IdleEnd) -> None:
        self._robot(ev.robot)["energy_wh"] += ev.energy_wh

    def _on_charge_start(self, ev: ChargeStart) -> None:
        self._start_busy(ev)
        self._robot(ev.robot)["charges"] += 1

    def _on_charge_end(self, ev: ChargeEnd) -> None:
        self._end_busy(ev)
        self._robot(ev.robot)["charged_wh"] += ev.energy_in_wh

    def _on_fault(self, ev: Fault) -> None:
        self._robot(ev.robot)["faults"] += 1

    def _on_dropped(self, ev: Dropped) -> None:
        self.tasks[ev.task].update(end_s=ev.t, outcome="dropped")

    def _on_run_end(self, ev: RunEnd) -> None:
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
