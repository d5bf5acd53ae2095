"""Scenarios as frozen, validated data (MODEL.md, docs/ARCHITECTURE.md habit 3).

A scenario is a TOML file with the sections below; every field carries its unit in its name.
Built-in scenarios ship as package data in ``desim/data/scenarios``; a scenario may also be any
TOML path, and its ``station.layout`` / ``station.map`` may name a file relative to it.

Variants are made with :func:`with_overrides` (``model_copy(update=...)`` on a frozen model,
then re-validated), never by mutating.
"""

from __future__ import annotations

import math
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path as FsPath
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from desim.errors import ScenarioError

__all__ = [
    "EmergentSpec",
    "EnergySpec",
    "FaultSpec",
    "HorizonSpec",
    "LyapunovSpec",
    "NoiseSpec",
    "RobotSpec",
    "Scenario",
    "StationSpec",
    "TaskKindSpec",
    "TaskSpec",
    "TwinSpec",
    "builtin_names",
    "load_scenario",
    "scenario_digest",
    "with_overrides",
    "with_run_options",
]


# Physical bounds (issue 15): every accepted scenario runs to its horizon in time bounded by
# its events, never by a time span divided by a tiny step, and every number is finite.
MAX_NAME = 64  # characters of a scenario, kind, equipment or policy name
MAX_FILE_NAME = 255  # characters of a station file name (one path component on most systems)
MAX_HORIZON_S = 1.0e7  # about 116 days
MAX_EXPECTED_TASKS = 1.0e6  # expected arrivals over the horizon
MAX_STATION_FILE_BYTES = 64 * 2**20  # layouts and maps are far smaller
MIN_STEP_S = 1.0  # shortest slot, 'wait', sync period, time between faults, repair (s)

Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME, pattern=r"^[^\x00-\x1f\x7f]+$")]


def _numeric(annotation: Any) -> bool:
    """Whether a field's annotation holds numbers (int or float, maybe in a list or dict)."""
    if annotation is bool:
        return False
    if annotation in (int, float):
        return True
    origin = typing.get_origin(annotation)
    if origin is Annotated:
        return _numeric(typing.get_args(annotation)[0])
    if origin in (list, dict, typing.Union, types.UnionType):
        return any(_numeric(a) for a in typing.get_args(annotation))
    return False


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, list | tuple):
        return any(_has_bool(v) for v in value)
    if isinstance(value, dict):
        return any(_has_bool(v) for v in value.values())
    return False


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_numbers(cls, value: Any, info: Any) -> Any:
        # pydantic's lax mode reads true as 1: a boolean is never a count, rate or weight here
        field = cls.model_fields.get(info.field_name)
        if field is not None and _numeric(field.annotation) and _has_bool(value):
            raise ValueError("expected a number, not a boolean")
        return value


class StationSpec(_Frozen):
    """Where the station comes from: a layout in the project's legend, or a MovingAI map."""

    layout: str | None = Field(
        None,
        min_length=1,
        max_length=MAX_FILE_NAME,
        description="station layout file (project legend), name or path",
    )
    map: str | None = Field(
        None, min_length=1, max_length=MAX_FILE_NAME, description="MovingAI .map file, name or path"
    )
    cell_m: float = Field(1.0, gt=0, le=100.0, description="cell edge length in metres")
    n_points: int = Field(
        30, ge=1, le=10_000, description="inspection points drawn on a MovingAI map"
    )
    n_docks: int = Field(3, ge=1, le=1000, description="docks drawn on a MovingAI map")
    point_kinds: list[Name] = Field(
        default_factory=lambda: ["valve", "meter", "regulator", "filter"],
        min_length=1,
        max_length=64,
        description="equipment kinds assigned round-robin to points drawn on a MovingAI map",
    )
    equipment_weights: dict[Name, Annotated[float, Field(gt=0, le=1e6)]] = Field(
        default_factory=dict,
        max_length=64,
        description="inspection weight of a point by equipment kind (default 1.0)",
    )
    field_cache_mib: float = Field(
        512.0, gt=0, description="memory budget of the cached distance fields (MiB, LRU)"
    )

    @model_validator(mode="after")
    def _one_source(self) -> StationSpec:
        if (self.layout is None) == (self.map is None):
            raise ValueError("station: give exactly one of 'layout' or 'map'")
        return self


class RobotSpec(_Frozen):
    """The fleet: speed, battery and power figures (MODEL.md section 5)."""

    count: int = Field(4, ge=1, le=500, description="number of robots M")
    speed_mps: float = Field(1.0, gt=0, le=100.0, description="nominal speed v (m/s)")
    battery_wh: float = Field(500.0, gt=0, le=1e6, description="battery capacity (Wh)")
    initial_battery_frac: float = Field(1.0, gt=0, le=1.0, description="battery at t=0 / capacity")
    move_wh_per_m: float = Field(
        0.05, ge=0, le=1e3, description="energy per metre moved eta (Wh/m)"
    )
    idle_w: float = Field(10.0, ge=0, le=1e5, description="power drawn while idle (W)")
    charge_w: float = Field(250.0, gt=0, le=1e6, description="charging power at a dock (W)")
    reserve_frac: float = Field(0.15, ge=0, lt=1.0, description="battery reserve kept after a task")
    auto_charge_frac: float = Field(
        0.5,
        ge=0,
        le=1.0,
        description="an idle robot with nothing to do below this battery fraction goes to charge",
    )


class TaskKindSpec(_Frozen):
    """One kind of inspection: its nominal service time, energy and priority."""

    service_s: float = Field(gt=0, le=604_800.0, description="nominal service time (s)")
    inspect_wh: float = Field(ge=0, le=1e4, description="information-processing energy theta (Wh)")
    priority: int = Field(1, ge=1, le=9, description="priority level k (1 = lowest)")
    equipment: list[Name] = Field(
        default_factory=list,
        max_length=64,
        description="equipment kinds whose points need this inspection",
    )


class EmergentSpec(_Frozen):
    """Emergent alarms: Poisson arrivals of top-priority tasks with a deadline."""

    rate_per_min: float = Field(0.05, ge=0, le=600.0, description="alarm arrival rate (1/min)")
    deadline_s: float = Field(
        600.0, gt=0, le=MAX_HORIZON_S, description="deadline after arrival (s)"
    )
    service_s: float = Field(
        240.0, gt=0, le=604_800.0, description="nominal service time of an alarm (s)"
    )
    inspect_wh: float = Field(3.0, ge=0, le=1e4, description="processing energy of an alarm (Wh)")


class TaskSpec(_Frozen):
    """Routine inspection tasks and the queue (MODEL.md section 4)."""

    routine_rate_per_min: float = Field(
        0.3,
        ge=0,
        le=600.0,
        description="routine arrival rate chi (1/min); up to 10 a second (a 500-robot yard)",
    )
    levels: int = Field(3, ge=1, le=9, description="priority levels K; emergent tasks get K")
    kinds: dict[Name, TaskKindSpec] = Field(max_length=64, description="routine task kinds by name")
    emergent: EmergentSpec = Field(default_factory=EmergentSpec)
    routine_deadline_s: float | None = Field(
        None, gt=0, le=MAX_HORIZON_S, description="routine deadline (s) or none"
    )
    preempt: bool = Field(False, description="an alarm may interrupt a robot on a routine task")
    drop_late: bool = Field(False, description="drop a waiting task once past its deadline")
    candidates: int = Field(8, ge=1, le=64, description="candidate tasks shown per decision")
    wait_s: float = Field(
        60.0,
        ge=MIN_STEP_S,
        le=86_400.0,
        description="longest 'wait' before the robot decides again (s); at least 1 s, so that "
        "a 'wait' always lets the clock advance",
    )

    @model_validator(mode="after")
    def _priorities_in_range(self) -> TaskSpec:
        for name, kind in self.kinds.items():
            if kind.priority > self.levels:
                raise ValueError(
                    f"tasks.kinds.{name}.priority: {kind.priority} is above tasks.levels={self.levels}"
                )
        if not self.kinds:
            raise ValueError("tasks.kinds: at least one routine task kind is needed")
        return self


class FaultSpec(_Frozen):
    """Robot faults: exponential time between failures, fixed repair time."""

    mtbf_s: float | None = Field(
        None,
        ge=MIN_STEP_S,
        le=1e12,
        description="mean time between failures (s); none = off",
    )
    repair_s: float = Field(600.0, ge=MIN_STEP_S, le=MAX_HORIZON_S, description="repair time (s)")


class NoiseSpec(_Frozen):
    """Physical perturbations: per-leg factors (1 + eps), eps ~ N(0, sigma) (MODEL.md section 5)."""

    speed_noise: float = Field(0.05, ge=0, le=0.5, description="sigma of the speed factor")
    energy_noise: float = Field(0.05, ge=0, le=0.5, description="sigma of the energy factor")
    service_noise: float = Field(0.05, ge=0, le=0.5, description="sigma of the service-time factor")
    speed_bias: float = Field(
        0.0,
        gt=-0.9,
        le=1.0,
        description="systematic speed error: true speed = nominal * (1 + bias)",
    )
    energy_bias: float = Field(0.0, gt=-0.9, le=1.0, description="systematic energy error")


class EnergySpec(_Frozen):
    """The energy budget behind the deficit queue D."""

    budget_wh_per_slot: float = Field(
        1.5,
        ge=0,
        le=1e6,
        description="energy budget per slot E-bar (Wh); D grows when a slot uses more",
    )


class LyapunovSpec(_Frozen):
    """Constants of the drift-plus-penalty reward (MODEL.md section 7)."""

    priority_weights: list[Annotated[float, Field(ge=0, le=1e6)]] = Field(
        default_factory=lambda: [1.0, 2.0, 4.0], description="w_k of Q_k, one per level"
    )
    backlog_weight: float = Field(1.0, ge=0, le=1e6, description="w_B of the buffer queue B")
    v: float = Field(1.0, ge=0, le=1e6, description="penalty weight V")
    w_energy: float = Field(0.5, ge=0, le=1e6, description="alpha, weight of energy in the cost")
    w_time: float = Field(0.5, ge=0, le=1e6, description="beta, weight of time in the cost")
    time_weight_wh_per_min: float = Field(
        1.0, ge=0, le=1e6, description="phi, minutes to Wh-equivalent"
    )
    reward_scale: float = Field(100.0, ge=1e-6, le=1e12, description="R, reward normalizer")


class TwinSpec(_Frozen):
    """How the twin follows the physical plant (MODEL.md section 9)."""

    sync_s: float | None = Field(
        None,
        ge=MIN_STEP_S,
        le=MAX_HORIZON_S,
        description="sync period (s); none = at every decision epoch",
    )
    sync_latency_s: float = Field(
        0.0, ge=0, le=86_400.0, description="age of a snapshot when it arrives (s)"
    )
    sync_loss: float = Field(0.0, ge=0, le=1.0, description="probability that a sync is lost")
    calibrate: bool = Field(True, description="estimate speed, energy and service from reports")
    calibration_rate: float = Field(
        0.1, gt=0, le=1.0, description="weight of a new report in the moving averages"
    )
    forecast_s: float = Field(
        1800.0,
        ge=0,
        le=86_400.0,
        description="look-ahead of the completion-time forecast at a sync (s); 0 = off",
    )


class HorizonSpec(_Frozen):
    """Slots of length Delta; a run simulates horizon_slots * slot_s seconds."""

    slot_s: float = Field(
        60.0, ge=MIN_STEP_S, le=3600.0, description="slot length Delta (s), 1 s to 1 h"
    )
    horizon_slots: int = Field(300, ge=1, le=1_000_000, description="number of slots T")

    @model_validator(mode="after")
    def _horizon_bounded(self) -> HorizonSpec:
        if self.slot_s * self.horizon_slots > MAX_HORIZON_S:
            raise ValueError(
                f"horizon: slot_s x horizon_slots = {self.slot_s * self.horizon_slots:g} s "
                f"is above {MAX_HORIZON_S:g} s"
            )
        return self

    @property
    def horizon_s(self) -> float:
        """Simulated length of a run (s)."""
        return self.slot_s * self.horizon_slots


class Scenario(_Frozen):
    """A whole scenario: station, fleet, tasks, faults, noise, Lyapunov constants, horizon."""

    name: Name = Field(description="scenario name")
    description: str = Field("", max_length=2000)
    seed: int = Field(0, ge=0, le=2**63 - 1, description="default seed of a run")
    station: StationSpec
    robots: RobotSpec = Field(default_factory=RobotSpec)
    tasks: TaskSpec
    faults: FaultSpec = Field(default_factory=FaultSpec)
    noise: NoiseSpec = Field(default_factory=NoiseSpec)
    energy: EnergySpec = Field(default_factory=EnergySpec)
    lyapunov: LyapunovSpec = Field(default_factory=LyapunovSpec)
    horizon: HorizonSpec = Field(default_factory=HorizonSpec)
    twin: TwinSpec = Field(default_factory=TwinSpec)
    base_dir: str = Field("", description="folder that relative station files are read from")
    policy: Name = Field("greedy", description="default allocator of this scenario")

    @field_validator("name")
    @classmethod
    def _name_nonempty(cls, v: str) -> str:
        if not v.strip():
            raise ValueError("must not be empty")
        return v

    @model_validator(mode="after")
    def _weights_match_levels(self) -> Scenario:
        if len(self.lyapunov.priority_weights) != self.tasks.levels:
            raise ValueError(
                f"lyapunov.priority_weights: {len(self.lyapunov.priority_weights)} weights "
                f"for tasks.levels={self.tasks.levels}"
            )
        rate = self.tasks.routine_rate_per_min + self.tasks.emergent.rate_per_min
        expected = rate * self.horizon.horizon_s / 60.0
        if expected > MAX_EXPECTED_TASKS:
            raise ValueError(
                f"tasks: about {expected:.3g} tasks expected over the horizon "
                f"(limit {MAX_EXPECTED_TASKS:g}); lower the rates or the horizon"
            )
        return self

    def resolve(self, name: str, kind: Literal["layouts", "maps"]) -> FsPath:
        """Find a station file: a path relative to the scenario, or a shipped one by name."""
        field = "station.layout" if kind == "layouts" else "station.map"
        candidate = FsPath(self.base_dir, name) if self.base_dir else FsPath(name)
        shipped = resources.files("desim") / "data" / kind / name
        found, size = None, 0
        try:
            for path in (candidate, FsPath(str(shipped))):
                if path.is_file():
                    found, size = path, path.stat().st_size
                    break
        except (OSError, ValueError) as err:  # a name too long, a NUL byte
            raise ScenarioError(f"{field}: cannot look up file {excerpt(name)} ({err})") from None
        if found is not None:
            if size > MAX_STATION_FILE_BYTES:
                raise ScenarioError(
                    f"{field}: file {excerpt(name)} is larger than {MAX_STATION_FILE_BYTES} "
                    "bytes, not a station file"
                )
            return found
        raise ScenarioError(
            f"{field}: file {excerpt(name)} not found (looked in {excerpt(str(candidate))} "
            f"and shipped {kind})"
        )


def _scenario_dir() -> FsPath:
    return FsPath(str(resources.files("desim") / "data" / "scenarios"))


def builtin_names() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in _scenario_dir().glob("*.toml"))


def excerpt(text: str, limit: int = 60) -> str:
    """A short, escaped, quoted excerpt of ``text`` for an error message (never a whole file)."""
    shown = repr(text[:limit])
    return shown + ("..." if len(text) > limit else "")


def _format_validation(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "(top level)"
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown field"
    return f"{source}: field '{where}': {msg}"


def parse_scenario(data: dict[str, Any], source: str, base_dir: str = "") -> Scenario:
    """Validate a scenario dictionary; errors become one-line ScenarioErrors naming the field."""
    data = dict(data)
    if base_dir:
        data["base_dir"] = base_dir
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(_format_validation(err, source)) from None


def read_toml(
    path: FsPath, what: str = "scenario file", error: type[ValueError] = ScenarioError
) -> dict[str, Any]:
    """The tables of TOML file ``path``; a missing, unreadable or invalid file raises
    ``error`` with one line naming it (``what``: the kind of file, for the message)."""
    if not path.is_file():
        raise error(f"{path}: {what} not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as err:
        raise error(f"{path}: not valid TOML ({err})") from None
    except (OSError, UnicodeDecodeError) as err:
        raise error(f"{path}: cannot read ({err})") from None


def load_scenario(name_or_path: str) -> Scenario:
    """Load a built-in scenario by name, or a TOML file by path."""
    path = FsPath(name_or_path)
    if not path.suffix:
        builtin = _scenario_dir() / f"{name_or_path}.toml"
        if builtin.is_file():
            path = builtin
        else:
            names = ", ".join(builtin_names())
            raise ScenarioError(
                f"scenario '{name_or_path}': no such built-in scenario (have: {names})"
            )
    data = read_toml(path)
    return parse_scenario(data, str(path), base_dir=str(path.parent))


def scenario_digest(scenario: Scenario) -> str:
    """SHA-256 of the scenario's fields as canonical JSON, without ``base_dir`` (where the file
    was read from), so one scenario has one digest on any machine, nor
    ``station.field_cache_mib`` (a memory budget of the distance-field cache, which changes
    no result). Station files are named, not hashed."""
    import hashlib

    text = scenario.model_dump_json(exclude={"base_dir": True, "station": {"field_cache_mib"}})
    return hashlib.sha256(text.encode()).hexdigest()


def with_overrides(scenario: Scenario, **dotted: Any) -> Scenario:
    """A validated variant: ``with_overrides(s, **{"robots.count": 6, "tasks.routine_rate_per_min": 0.5})``."""
    data = scenario.model_dump()
    for key, value in dotted.items():
        node = data
        parts = key.split(".")
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                raise ScenarioError(f"override '{key}': '{part}' is not a section")
            node = node[part]
        if parts[-1] not in node:
            raise ScenarioError(f"override '{key}': unknown field")
        node[parts[-1]] = value
    return parse_scenario(data, f"scenario '{scenario.name}'", base_dir=scenario.base_dir)


def with_run_options(
    scenario: Scenario,
    *,
    horizon_slots: int | None = None,
    robots: int | None = None,
    rate: float | None = None,
) -> Scenario:
    """The variant the command-line options ask for (None leaves a field as it is)."""
    updates: dict[str, Any] = {}
    if horizon_slots is not None:
        updates["horizon.horizon_slots"] = horizon_slots
    if robots is not None:
        updates["robots.count"] = robots
    if rate is not None:
        updates["tasks.routine_rate_per_min"] = rate
    return with_overrides(scenario, **updates) if updates else scenario


def offered_load(arrival_per_s: float, mean_busy_s: float, robots: int) -> float:
    """Offered load rho = arrival rate x mean busy time per task / M (MODEL.md section 4)."""
    return arrival_per_s * mean_busy_s / robots if robots else math.inf
