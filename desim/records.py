"""State as data (docs/ARCHITECTURE.md habit 17): the task and robot records a snapshot is made of.

SimPy generators cannot be copied, so everything a snapshot needs lives here, updated by the
plant at every transition; the robot process is only a driver that reads its record.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from planning import Cell, Path

__all__ = ["Counters", "RobotRecord", "Status", "Task", "TaskState"]


class Status(enum.Enum):
    """What a robot is doing. ``queued``: waiting at a dock for a free charger."""

    IDLE = "idle"
    TRAVELLING = "travelling"
    INSPECTING = "inspecting"
    TO_DOCK = "to_dock"
    QUEUED = "queued"
    CHARGING = "charging"
    FAILED = "failed"


@dataclass(frozen=True)
class Counters:
    """The plant's running counters: next task id, next arrival times (s), tasks generated
    and completed, energy (Wh), the integral of the backlog B (task-minutes) up to
    ``backlog_t`` (s), whether the horizon was reached, decisions answered."""

    next_task_id: int
    next_routine_t: float
    next_emergent_t: float
    generated: int
    completed: int
    energy_wh: float
    backlog_min: float
    backlog_t: float
    finished: bool
    decisions: int


class TaskState(enum.Enum):
    WAITING = "waiting"
    ASSIGNED = "assigned"
    IN_SERVICE = "in_service"
    DONE = "done"
    DROPPED = "dropped"


@dataclass(slots=True)
class Task:
    """A task: ``service_s`` is the nominal service time, ``remaining_s`` what is left of it."""

    id: int
    point: int
    kind: str
    priority: int
    arrival_t: float
    service_s: float
    inspect_wh: float
    deadline_t: float | None
    emergent: bool
    remaining_s: float
    state: TaskState = TaskState.WAITING
    robot: int | None = None
    start_t: float | None = None


@dataclass(slots=True)
class RobotRecord:
    """One robot's whole state. Times are absolute simulated seconds, energies Wh, lengths m.

    ``x, y, battery_wh`` hold at ``since_t``, the start of the current activity; the value at a
    later instant follows from the activity's rate (speed and energy per metre on a leg, idle
    power, charging power), so a snapshot can be taken at any instant.
    """

    id: int
    status: Status
    x: float
    y: float
    cell: Cell
    battery_wh: float
    since_t: float = 0.0
    task: int | None = None
    next_cell: Cell | None = None
    # travel
    path: Path | None = None
    path_cells: Sequence[Cell] = ()
    leg_speed_mps: float = 0.0
    leg_wh_per_m: float = 0.0
    leg_stop_m: float = 0.0
    leg_end_t: float = math.inf
    # service
    service_end_t: float = math.inf
    service_wh: float = 0.0
    service_factor: float = 1.0
    # dock
    dock: int | None = None
    charge_end_t: float = math.inf
    # failure and waiting
    repair_end_t: float = math.inf
    fault_cause: str = ""
    hold_until_t: float = 0.0
    next_fault_t: float = math.inf
    # totals
    distance_m: float = 0.0
    # runtime handles: never part of a snapshot
    process: Any = field(default=None, repr=False, compare=False)
    wake: Any = field(default=None, repr=False, compare=False)
    dock_request: Any = field(default=None, repr=False, compare=False)
