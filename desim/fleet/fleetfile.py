"""The fleet file: a site's own AGVs, its map and map frame, who may write the bus, and its
inspection plan (TOML, validated like scenarios; ``--fleet FILE``).

A site's AGVs are named by their own VDA 5050 ``manufacturer`` and ``serialNumber``, report
positions in their own map frame (``mapId``), and speak the standard's version their vendor
ships. This file says all of that, so that the master (and gastwin's emulator, standing in for
the site's AGVs) can map between the bus and the station grid::

    map_id = "yard-north"            # the mapId the AGVs report and the master sends
    operators = ["scada", "control-room"]   # accounts that may publish alarms and tasks
    master = "gastwin-master"        # the master's broker account

    [frame]                          # AGV map frame -> station frame (metres)
    origin = [12.5, -3.0]            # where the station's (0, 0) is in the AGV frame
    rotation_deg = 90.0              # the station's x axis, seen in the AGV frame
    snap_tolerance_m = 0.5           # a reported position snaps to a free cell within this

    [discover]                       # --discover admits only these manufacturers
    manufacturers = ["acme"]

    [[agvs]]
    manufacturer = "acme"
    serial_number = "A-0042"
    name = "north-1"                 # optional display name
    dock = 0                         # optional start dock (index into the station's docks)
    version = "2.0.0"                # optional: the VDA 5050 version it speaks

    [[plan]]                         # inspection plan (routine tasks; none: Poisson emulation)
    equipment = "compressor"         # or point = 3
    interval_h = 4.0
    service_s = 120.0                # optional: the task kind's service time
    priority = 1                     # optional
    hours = [[6.0, 22.0]]            # optional: allowed hours of the day

Where the issue was silent: the station frame is the plant's own (x east, y north, metres,
origin at the grid's corner); a point ``p`` of the AGV frame maps to the station frame as
``R(-rotation) (p - origin)``. Without a fleet file the master keeps gastwin's own naming
(``gastwin/agv0..``), map id ``station`` and the identity frame.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict, Field, ValidationError, field_validator, model_validator

from desim.errors import ScenarioError
from desim.scenario import _format_validation, _Frozen, read_toml, with_run_options

__all__ = [
    "AgvEntry",
    "FleetFile",
    "FleetFileError",
    "Frame",
    "PlanEntry",
    "VDA_VERSIONS",
    "check_docks",
    "fleet_scenario",
    "load_fleet",
    "parse_fleet",
]

#: the VDA 5050 versions gastwin's master speaks (``version`` in the header)
VDA_VERSIONS = ("2.0.0", "2.1.0", "3.0.0")

# a topic level: no MQTT wildcards or separators, no leading '$', printable
_LEVEL = re.compile(r"^[A-Za-z0-9._:-]+$")


class FleetFileError(ScenarioError):
    """A fleet file that cannot be used: the message is one line naming the file and field."""


def _level(value: str, what: str) -> str:
    if not _LEVEL.match(value):
        raise ValueError(
            f"{what} {value!r} cannot be an MQTT topic level (letters, digits and . _ : - only)"
        )
    return value


class Frame(_Frozen):
    """The AGVs' map frame relative to the station's (metres, degrees counter-clockwise)."""

    origin: tuple[float, float] = (0.0, 0.0)
    rotation_deg: float = 0.0
    snap_tolerance_m: float = Field(0.5, ge=0.0)

    @property
    def identity(self) -> bool:
        """Whether the frame is the station's own (no offset, no rotation)."""
        return self.origin == (0.0, 0.0) and self.rotation_deg % 360.0 == 0.0

    def to_station(self, x: float, y: float) -> tuple[float, float]:
        """A position of the AGV frame in the station frame."""
        a = math.radians(self.rotation_deg)
        dx, dy = x - self.origin[0], y - self.origin[1]
        return (math.cos(a) * dx + math.sin(a) * dy, -math.sin(a) * dx + math.cos(a) * dy)

    def to_agv(self, x: float, y: float) -> tuple[float, float]:
        """A position of the station frame in the AGV frame (the inverse of to_station)."""
        a = math.radians(self.rotation_deg)
        return (
            self.origin[0] + math.cos(a) * x - math.sin(a) * y,
            self.origin[1] + math.sin(a) * x + math.cos(a) * y,
        )

    def theta_to_station(self, theta: float) -> float:
        """A heading (rad) of the AGV frame in the station frame, in (-pi, pi]."""
        t = theta - math.radians(self.rotation_deg)
        return math.atan2(math.sin(t), math.cos(t))

    def theta_to_agv(self, theta: float) -> float:
        """A heading (rad) of the station frame in the AGV frame, in (-pi, pi]."""
        t = theta + math.radians(self.rotation_deg)
        return math.atan2(math.sin(t), math.cos(t))


class AgvEntry(_Frozen):
    """One AGV of the site, by its own VDA 5050 identity."""

    manufacturer: str = Field(min_length=1, max_length=64)
    serial_number: str = Field(min_length=1, max_length=64)
    name: str | None = Field(None, min_length=1, max_length=64)
    dock: int | None = Field(None, ge=0)
    version: Literal["2.0.0", "2.1.0", "3.0.0"] | None = None

    @field_validator("manufacturer", "serial_number")
    @classmethod
    def _topic_level(cls, v: str, info: Any) -> str:
        return _level(v, info.field_name)

    @property
    def key(self) -> tuple[str, str]:
        """The AGV's ``(manufacturer, serialNumber)``."""
        return (self.manufacturer, self.serial_number)

    @property
    def label(self) -> str:
        """The display name, or ``manufacturer/serialNumber``."""
        return self.name or f"{self.manufacturer}/{self.serial_number}"


class Discovery(_Frozen):
    """Which AGVs ``--discover`` may admit from their ``connection`` messages."""

    manufacturers: tuple[str, ...] = ()

    @field_validator("manufacturers")
    @classmethod
    def _levels(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(_level(m, "manufacturer") for m in v)


class PlanEntry(_Frozen):
    """One line of the inspection plan: a point (or every point of an equipment kind) inspected
    every ``interval_h`` hours, within the allowed hours of the day."""

    point: int | None = Field(None, ge=0)
    equipment: str | None = Field(None, min_length=1)
    interval_h: float = Field(gt=0.0)
    kind: str | None = Field(None, min_length=1)
    service_s: float | None = Field(None, gt=0.0)
    priority: int | None = Field(None, ge=0)
    hours: tuple[tuple[float, float], ...] = ()

    @model_validator(mode="after")
    def _one_target(self) -> PlanEntry:
        if (self.point is None) == (self.equipment is None):
            raise ValueError("give exactly one of 'point' and 'equipment'")
        for lo, hi in self.hours:
            if not (0.0 <= lo < hi <= 24.0):
                raise ValueError(f"hours: window [{lo}, {hi}] is not within 0-24 with start < end")
        return self


class FleetFile(_Frozen):
    """A site's fleet: its AGVs, map, frame, bus accounts and inspection plan."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    map_id: str = Field("station", min_length=1, max_length=128)
    master: str = Field("gastwin-master", min_length=1)
    operators: tuple[str, ...] = ()
    frame: Frame = Frame()
    discover: Discovery = Discovery()
    agvs: tuple[AgvEntry, ...] = ()
    plan: tuple[PlanEntry, ...] = ()
    #: where the file was read from (for messages), not a field of the file
    source: str = Field("fleet file", exclude=True)

    @field_validator("master", "operators")
    @classmethod
    def _accounts(cls, v: Any) -> Any:
        names = (v,) if isinstance(v, str) else v
        for n in names:
            _level(n, "account")
        return v

    @model_validator(mode="after")
    def _unique(self) -> FleetFile:
        seen: set[tuple[str, str]] = set()
        serials: set[str] = set()
        names: set[str] = set()
        for i, agv in enumerate(self.agvs):
            if agv.key in seen:
                raise ValueError(
                    f"agvs.{i}: {agv.manufacturer}/{agv.serial_number} is listed twice"
                )
            if agv.serial_number in serials:
                # the master keys its twin, its orderIds and its store by serial number
                raise ValueError(
                    f"agvs.{i}: serial_number {agv.serial_number!r} is used by two "
                    "manufacturers (gastwin needs serial numbers unique within the fleet)"
                )
            seen.add(agv.key)
            serials.add(agv.serial_number)
            if agv.name is not None:
                if agv.name in names:
                    raise ValueError(f"agvs.{i}: name {agv.name!r} is used twice")
                names.add(agv.name)
        accounts = [self.master, *self.operators]
        if len(set(accounts)) != len(accounts):
            raise ValueError("master and operators: an account is named twice")
        if not self.agvs and not self.discover.manufacturers:
            raise ValueError("agvs: list at least one AGV, or allow manufacturers in [discover]")
        return self

    def robots(self, discover_max: int = 0) -> int:
        """How many robots the plant has: the file's AGVs plus the ``--discover-max`` slots."""
        return len(self.agvs) + discover_max

    def identity(self) -> dict[str, Any]:
        """What a master store of this fleet must match: its AGVs, map and frame."""
        return {
            "agvs": [list(a.key) for a in self.agvs],
            "map_id": self.map_id,
            "frame": [*self.frame.origin, self.frame.rotation_deg],
        }

    def find(self, manufacturer: str, serial: str) -> AgvEntry | None:
        """The entry of an AGV by its identity, or None."""
        for agv in self.agvs:
            if agv.key == (manufacturer, serial):
                return agv
        return None


def fleet_scenario(fleet: FleetFile, scenario: Any, discover_max: int = 0) -> Any:
    """The scenario with the fleet's robot count (its AGVs plus ``discover_max`` slots); a
    FleetFileError if the scenario cannot hold that many robots."""
    n = fleet.robots(discover_max)
    try:
        return with_run_options(scenario, robots=n)
    except ScenarioError as err:
        raise FleetFileError(
            f"{fleet.source}: agvs: the station cannot hold {n} robots ({err})"
        ) from None


def check_docks(fleet: FleetFile, docks: int) -> None:
    """Every AGV's start dock is one of the station's ``docks``."""
    for i, agv in enumerate(fleet.agvs):
        if agv.dock is not None and agv.dock >= docks:
            raise FleetFileError(
                f"{fleet.source}: agvs.{i}.dock: {agv.dock} is not a dock of the station "
                f"(it has {docks}: 0..{docks - 1})"
            )


def parse_fleet(data: dict[str, Any], source: str) -> FleetFile:
    """Validate a fleet dictionary; errors become one-line FleetFileErrors naming the field."""
    try:
        return FleetFile.model_validate({**data, "source": source})
    except ValidationError as err:
        raise FleetFileError(_format_validation(err, source)) from None


def load_fleet(path: str | Path) -> FleetFile:
    """Read and validate a fleet file (TOML)."""
    p = Path(path)
    data = read_toml(p, "fleet file", FleetFileError)
    if "source" in data:
        raise FleetFileError(f"{p}: field 'source': unknown field")
    return parse_fleet(data, str(p))
