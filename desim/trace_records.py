"""The trace's record types: one frozen dataclass per kind, each with the simulated time ``t``
(s) and its kind name (``event`` in JSON), and :data:`EVENT_TYPES`, the kinds by name.

Part of :mod:`desim.trace` (which re-exports every name here): changing a record's fields
changes the golden traces (CONTRIBUTING.md).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, ClassVar

from desim.frozen import fast_frozen_init

__all__ = [
    "EVENT_TYPES",
    "TRACE_FORMAT",
    "Assigned",
    "ChargeEnd",
    "ChargeStart",
    "Decided",
    "Dropped",
    "Fault",
    "IdleEnd",
    "InspectEnd",
    "InspectStart",
    "LegEnd",
    "LegStart",
    "Preempted",
    "Repaired",
    "Requeued",
    "RunEnd",
    "RunStart",
    "Sync",
    "TaskArrived",
    "TaskCarried",
    "TraceEvent",
]

TRACE_FORMAT = 2


@dataclass(frozen=True, slots=True)
class TraceEvent:
    """Base of all trace records: ``t`` is the simulated time in seconds."""

    kind: ClassVar[str] = "event"
    t: float

    def to_dict(self) -> dict[str, Any]:
        """Plain dict with the kind under ``event``."""
        out: dict[str, Any] = {"event": self.kind}
        for f in fields(self):
            out[f.name] = getattr(self, f.name)
        return out


@dataclass(frozen=True, slots=True)
class RunStart(TraceEvent):
    """First record: what a metric needs to know about the run."""

    kind: ClassVar[str] = "run_start"
    scenario: str
    seed: int
    robots: int
    levels: int
    horizon_s: float
    slot_s: float
    battery_wh: float
    w_energy: float
    w_time: float
    time_weight_wh_per_min: float
    budget_wh_per_slot: float
    physical: bool
    trace_format: int = TRACE_FORMAT
    allocator: str = ""
    scenario_digest: str = ""


@dataclass(frozen=True, slots=True)
class TaskCarried(TraceEvent):
    """A run rebuilt from a snapshot starts with its open tasks: one record each."""

    kind: ClassVar[str] = "task_carried"
    task: int
    arrival_t: float
    priority: int
    emergent: bool
    deadline_t: float | None
    start_t: float | None
    state: str


@dataclass(frozen=True, slots=True)
class TaskArrived(TraceEvent):
    kind: ClassVar[str] = "task_arrived"
    task: int
    point: int
    task_kind: str
    priority: int
    service_s: float
    deadline_t: float | None
    emergent: bool


@dataclass(frozen=True, slots=True)
class Decided(TraceEvent):
    """A decision epoch was answered: ``action`` index, how many actions were valid."""

    kind: ClassVar[str] = "decided"
    robot: int
    action: int
    n_valid: int
    preemptive: bool


@dataclass(frozen=True, slots=True)
class Assigned(TraceEvent):
    kind: ClassVar[str] = "assigned"
    robot: int
    task: int
    distance_m: float


@dataclass(frozen=True, slots=True)
class LegStart(TraceEvent):
    """A robot starts moving along ``waypoints`` (metres) towards a task point or a dock."""

    kind: ClassVar[str] = "leg_start"
    robot: int
    task: int | None
    purpose: str
    length_m: float
    speed_mps: float
    end_t: float
    waypoints: tuple[tuple[float, float], ...]


@dataclass(frozen=True, slots=True)
class LegEnd(TraceEvent):
    kind: ClassVar[str] = "leg_end"
    robot: int
    task: int | None
    x: float
    y: float
    distance_m: float
    energy_wh: float
    interrupted: bool


@dataclass(frozen=True, slots=True)
class InspectStart(TraceEvent):
    """Service starts: ``service_s`` is its actual length, ``nominal_s`` the nominal one."""

    kind: ClassVar[str] = "inspect_start"
    robot: int
    task: int
    service_s: float
    nominal_s: float


@dataclass(frozen=True, slots=True)
class InspectEnd(TraceEvent):
    """End of service: ``completed`` is false when interrupted (energy is then pro rata)."""

    kind: ClassVar[str] = "inspect_end"
    robot: int
    task: int
    energy_wh: float
    completed: bool


@dataclass(frozen=True, slots=True)
class Preempted(TraceEvent):
    kind: ClassVar[str] = "preempted"
    robot: int
    task: int
    by_task: int
    remaining_s: float


@dataclass(frozen=True, slots=True)
class Requeued(TraceEvent):
    """A task goes back to the waiting queue Q, keeping its arrival time."""

    kind: ClassVar[str] = "requeued"
    task: int
    reason: str
    remaining_s: float


@dataclass(frozen=True, slots=True)
class ChargeStart(TraceEvent):
    kind: ClassVar[str] = "charge_start"
    robot: int
    dock: int
    battery_wh: float


@dataclass(frozen=True, slots=True)
class ChargeEnd(TraceEvent):
    kind: ClassVar[str] = "charge_end"
    robot: int
    dock: int
    battery_wh: float
    energy_in_wh: float
    interrupted: bool


@dataclass(frozen=True, slots=True)
class IdleEnd(TraceEvent):
    """An idle stretch [start_t, t) ended; idle power over it was ``energy_wh``."""

    kind: ClassVar[str] = "idle_end"
    robot: int
    start_t: float
    energy_wh: float


@dataclass(frozen=True, slots=True)
class Fault(TraceEvent):
    kind: ClassVar[str] = "fault"
    robot: int
    cause: str
    task: int | None
    repair_end_t: float


@dataclass(frozen=True, slots=True)
class Repaired(TraceEvent):
    kind: ClassVar[str] = "repaired"
    robot: int


@dataclass(frozen=True, slots=True)
class Dropped(TraceEvent):
    kind: ClassVar[str] = "dropped"
    task: int


@dataclass(frozen=True, slots=True)
class Sync(TraceEvent):
    """The twin was rebuilt from a physical snapshot taken at ``snapshot_t`` (or the link lost it)."""

    kind: ClassVar[str] = "sync"
    snapshot_t: float
    lost: bool
    position_err_m: float
    battery_err_wh: float


@dataclass(frozen=True, slots=True)
class RunEnd(TraceEvent):
    """The horizon was reached. ``trace_digest``: SHA-256 of every line before this one."""

    kind: ClassVar[str] = "run_end"
    trace_digest: str = ""


EVENT_TYPES: dict[str, type[TraceEvent]] = {
    cls.kind: cls
    for cls in (
        RunStart,
        TaskCarried,
        TaskArrived,
        Decided,
        Assigned,
        LegStart,
        LegEnd,
        InspectStart,
        InspectEnd,
        Preempted,
        Requeued,
        ChargeStart,
        ChargeEnd,
        IdleEnd,
        Fault,
        Repaired,
        Dropped,
        Sync,
        RunEnd,
    )
}
for _cls in EVENT_TYPES.values():
    fast_frozen_init(_cls)  # the plant makes several records an event
_FIELD_NAMES: dict[type[TraceEvent], tuple[str, ...]] = {
    cls: tuple(f.name for f in fields(cls)) for cls in EVENT_TYPES.values()
}
