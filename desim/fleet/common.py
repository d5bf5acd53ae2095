"""What master and emulator share: topics, names, the simulated clock, the task schedule and
the order geometry (paths on the station's grid as VDA 5050 nodes and edges)."""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

from desim.fleet.messages import VERSION, iso_timestamp
from desim.fleet.versions import interface
from desim.records import Task
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.station import StationMap
from desim.trace import Recorder, TaskArrived
from planning import Path

__all__ = [
    "ALARM_TOPIC",
    "INTERFACE",
    "MANUFACTURER",
    "MAP_ID",
    "HeaderIds",
    "Outgoing",
    "SUMMARY_TOPIC",
    "TWIN_TOPIC",
    "SimClock",
    "TaskSchedule",
    "agv_serials",
    "only_alarms",
    "only_routine",
    "path_to",
    "topic",
]

INTERFACE = "uagv/v2"
MANUFACTURER = "gastwin"
MAP_ID = "station"
#: gastwin's own topic for alarms (JSON: point, kind, priority, deadline_s)
ALARM_TOPIC = "gastwin/v1/alarm"
#: where the master publishes its summary when it stops (JSON, see MasterCore.summary)
SUMMARY_TOPIC = "gastwin/v1/summary"
#: where the master publishes its twin of the fleet for the live view (JSON, see MasterCore.twin_view)
TWIN_TOPIC = "gastwin/v1/twin"


@dataclass(frozen=True)
class Outgoing:
    """A message to publish: topic, JSON payload (bytes), and what it is."""

    topic: str
    payload: bytes
    kind: str  # "order" | "instantActions" | "state" | "connection" | "alarm"


def topic(manufacturer: str, serial: str, sub: str, version: str = VERSION) -> str:
    """``uagv/v2/{manufacturer}/{serialNumber}/{sub}`` (VDA 5050 2.0 section 6.1); for 3.0
    ``uagv/v3/...`` (:func:`desim.fleet.versions.interface`)."""
    prefix = INTERFACE if version == VERSION else interface(version)
    return f"{prefix}/{manufacturer}/{serial}/{sub}"


class HeaderIds:
    """The header of each message sent: ``headerId`` counts up per AGV and topic (VDA 5050
    2.0 section 6.2), the timestamp is the wall time of simulated instant ``t``."""

    def __init__(self, manufacturer: str, clock: SimClock):
        self.manufacturer, self.clock = manufacturer, clock
        self._next: Counter[str] = Counter()

    def reset(self, serial: str) -> None:
        """Count from 0 again for ``serial`` (an AGV that restarts)."""
        for key in [k for k in self._next if k.startswith(f"{serial}/")]:
            del self._next[key]

    def header(self, serial: str, sub: str, t: float, manufacturer: str | None = None) -> dict:
        """The next header of ``serial`` on ``sub`` (``manufacturer``: the AGV's own, when
        the fleet is not one manufacturer's)."""
        key = f"{serial}/{sub}"
        hid = self._next[key]
        self._next[key] += 1
        return {
            "headerId": hid,
            "timestamp": iso_timestamp(self.clock.wall(t)),
            "manufacturer": self.manufacturer if manufacturer is None else manufacturer,
            "serialNumber": serial,
        }


def agv_serials(count: int) -> list[str]:
    """Serial numbers of the plant's robots on the bus: robot i is ``agv{i}``."""
    return [f"agv{i}" for i in range(count)]


class SimClock:
    """Simulated seconds as a linear function of wall time: ``(wall - start) * speed``.

    Messages carry wall-clock timestamps (as the standard wants); each side maps them to its
    simulated clock with its own start, so a constant offset between processes only shifts
    which wall instant counts as t = 0."""

    def __init__(self, speed: float = 1.0, start: datetime | None = None):
        if not speed > 0:
            raise ValueError(f"speed: must be > 0, got {speed}")
        self.speed = float(speed)
        self.start = start if start is not None else datetime.now(UTC)

    def now(self) -> float:
        """The simulated time now (s)."""
        return self.at(datetime.now(UTC))

    def at(self, wall: datetime) -> float:
        """The simulated time (s) of wall-clock instant ``wall``."""
        return (wall - self.start).total_seconds() * self.speed

    def wall(self, t: float) -> datetime:
        """The wall-clock instant of simulated time ``t`` (s)."""
        return self.start + timedelta(seconds=t / self.speed)


def only_routine(scenario: Scenario) -> Scenario:
    """The scenario with emergent arrivals off (the master's schedule: alarms come by bus)."""
    tasks = scenario.tasks
    return scenario.model_copy(
        update={
            "tasks": tasks.model_copy(
                update={"emergent": tasks.emergent.model_copy(update={"rate_per_min": 0.0})}
            )
        }
    )


def only_alarms(scenario: Scenario) -> Scenario:
    """The scenario with routine arrivals off (the emulator's alarm system)."""
    return scenario.model_copy(
        update={"tasks": scenario.tasks.model_copy(update={"routine_rate_per_min": 0.0})}
    )


class TaskSchedule:
    """Task arrivals exactly as the plant draws them for ``seed`` (same named RNG streams):
    a plant that nobody allocates for, run only for its arrival processes."""

    def __init__(self, scenario: Scenario, seed: int, station: StationMap | None = None):
        self._new: list[TaskArrived] = []
        recorder = Recorder(keep=False, digest=False)
        recorder.listen(self._on_event)
        self.sim = Simulation(
            scenario, seed, physical=False, recorder=recorder, station=station, faults=False
        )

    def _on_event(self, ev) -> None:
        if isinstance(ev, TaskArrived):
            self._new.append(ev)

    def advance(self, t: float) -> list[TaskArrived]:
        """Run the schedule to ``t`` (s, capped at the horizon); the arrivals since last call."""
        t = min(t, self.sim.horizon_s)
        if t > self.sim.now:
            self.sim.env.run(until=t)
        new, self._new = self._new, []
        return new


def path_to(station: StationMap, xy: tuple[float, float], goal_cell) -> Path:
    """The exact shortest path from position ``xy`` to ``goal_cell``, simplified to its corners
    (its first waypoint is ``xy`` itself when that is off the centre of its cell)."""
    grid = station.grid
    start = grid.cell_at_xy(*xy)
    path = station.distances.path(start, goal_cell)
    if path is None:
        raise ValueError(f"no path from {start} to {goal_cell}")
    cx, cy = grid.cell_center_xy(start)
    if math.hypot(xy[0] - cx, xy[1] - cy) > 1e-6:
        path = path.prepend(xy)
    return path.simplified()


@dataclass(frozen=True)
class TaskInfo:
    """What an ``inspect`` action carries (its actionParameters)."""

    task: int
    kind: str
    service_s: float
    point: int

    @classmethod
    def of(cls, task: Task) -> TaskInfo:
        """What the inspect action of ``task`` carries (its remaining service time)."""
        return cls(task.id, task.kind, task.remaining_s, task.point)
