"""Validation of a trace file, record by record (trace format 2, issue 15).

:class:`TraceCheck` is fed the lines of a JSONL trace in order and returns each as a typed
record, or raises :class:`~desim.errors.TraceError` naming the file and line. It checks:

- the line is a JSON object of a known kind with exactly that kind's fields (format 1:
  without the fields format 2 added), each of the right type (a boolean is not a number),
  every number finite and in a physical range;
- the first record is the only ``run_start``; nothing follows ``run_end``; time never runs
  back and no record is stamped after the horizon;
- every robot it names exists (``run_start.robots``), every priority is a level, every task
  it names has arrived (``task_arrived``) or was carried in (``task_carried``), and no task
  arrives twice;
- format 2: ``run_end.trace_digest`` is the SHA-256 of every line before it, so a dropped or
  edited line is found.

A format-1 trace (no ``trace_format`` in ``run_start``) reads with a note in ``notes``; so
does a format-2 trace without ``run_end`` (a run stopped before its horizon).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import fields
from typing import Any

from desim.errors import TraceError
from desim.trace import EVENT_TYPES, TRACE_FORMAT, LegStart, RunEnd, RunStart, TraceEvent

__all__ = ["TraceCheck"]

MAX_ROBOTS = 500  # the scenario's bound
MAX_LEVELS = 9
MAX_TIME_S = 1e9
MAX_LINE = 1_000_000  # characters of one record
MAX_WAYPOINTS = 100_000
_V2_ONLY = {RunStart: {"trace_format", "allocator", "scenario_digest"}, RunEnd: {"trace_digest"}}
_TASK_STATES = {"waiting", "assigned", "in_service"}
_PURPOSES = {"task", "dock"}
_BOOL_FIELDS = {"physical", "emergent", "preemptive", "interrupted", "completed", "lost"}
_STR_FIELDS = {
    "scenario",
    "task_kind",
    "purpose",
    "cause",
    "reason",
    "state",
    "allocator",
    "scenario_digest",
    "trace_digest",
}


class TraceCheck:
    """Validates the records of one trace in order (see the module docstring)."""

    def __init__(self, source: str = "<trace>"):
        self.source = source
        self.version: int | None = None
        self.notes: list[str] = []
        self.start: RunStart | None = None
        self.ended = False
        self.last_t = -math.inf
        self.tasks: set[int] = set()
        self._hash = hashlib.sha256()
        self._lineno = 0

    def _fail(self, what: str) -> TraceError:
        return TraceError(f"{self.source}:{self._lineno}: {what}")

    # ------------------------------------------------------------------ one line
    def feed(self, line: str, lineno: int) -> TraceEvent:
        """The record of ``line`` (line number ``lineno``), checked against what came before."""
        self._lineno = lineno
        text = line.rstrip("\r\n")
        if len(text) > MAX_LINE:
            raise self._fail(f"a record of more than {MAX_LINE} characters")
        try:
            obj = json.loads(text, parse_constant=self._constant)
        except ValueError as err:
            raise self._fail(f"not a JSON record ({str(err)[:80]})") from None
        if not isinstance(obj, dict):
            raise self._fail("not a JSON object")
        if self.ended:
            raise self._fail("a record after run_end")
        kind = obj.get("event")
        cls = EVENT_TYPES.get(kind) if isinstance(kind, str) else None
        if cls is None:
            raise self._fail(f"unknown record kind {str(kind)[:40]!r}")
        if self.start is None and cls is not RunStart:
            raise self._fail(f"the first record is {kind}, expected run_start")
        if self.start is not None and cls is RunStart:
            raise self._fail("a second run_start")
        values = self._fields(cls, obj)
        event = cls(**values)
        self._check_refs(event, values)
        if isinstance(event, RunEnd):
            self._check_digest(event)
            self.ended = True
        self._hash.update(text.encode() + b"\n")
        return event

    @staticmethod
    def _constant(name: str) -> Any:
        raise ValueError(f"{name} is not a JSON number")

    def _fields(self, cls: type[TraceEvent], obj: dict[str, Any]) -> dict[str, Any]:
        names = [f.name for f in fields(cls)]
        optional = set()
        if cls is RunStart and "trace_format" not in obj:
            optional = _V2_ONLY[RunStart]
        elif cls is RunEnd and self.version is not None and self.version < 2:
            optional = _V2_ONLY[RunEnd]
        extra = sorted(str(k) for k in obj if k != "event" and k not in names)
        if extra:
            raise self._fail(f"{cls.kind}: unknown field {extra[0][:40]!r}")
        out: dict[str, Any] = {}
        for f in fields(cls):
            if f.name not in obj:
                if f.name in optional:
                    continue
                raise self._fail(f"{cls.kind}: missing field '{f.name}'")
            out[f.name] = self._value(cls, f.name, str(f.type), obj[f.name])
        if cls is RunStart and optional:
            out["trace_format"] = 1  # written before the format had a version
        return out

    # ------------------------------------------------------------------ one field
    def _value(self, cls: type[TraceEvent], name: str, typ: str, value: Any) -> Any:
        where = f"{cls.kind}.{name}"
        nullable = typ.endswith("| None")
        if value is None:
            if nullable:
                return None
            raise self._fail(f"{where}: null, expected a value")
        if name == "waypoints":
            return self._waypoints(where, value)
        if name in _BOOL_FIELDS:
            if not isinstance(value, bool):
                raise self._fail(f"{where}: expected true or false")
            return value
        if name in _STR_FIELDS:
            if not isinstance(value, str) or len(value) > 200:
                raise self._fail(f"{where}: expected a string of at most 200 characters")
            return value
        if typ.startswith("int"):
            if isinstance(value, bool) or not isinstance(value, int):
                raise self._fail(f"{where}: expected an integer")
            if not 0 <= value <= 2**53:
                raise self._fail(f"{where}: {value} out of range")
            return value
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self._fail(f"{where}: expected a number")
        x = float(value)
        if not math.isfinite(x):
            raise self._fail(f"{where}: not a finite number")
        if name in ("x", "y"):
            if abs(x) > 1e7:
                raise self._fail(f"{where}: {x:g} is not a position on a map")
        elif not 0.0 <= x <= MAX_TIME_S:
            raise self._fail(f"{where}: {x:g} outside [0, {MAX_TIME_S:g}]")
        return x

    def _waypoints(self, where: str, value: Any) -> tuple[tuple[float, float], ...]:
        if not isinstance(value, list) or not 1 <= len(value) <= MAX_WAYPOINTS:
            raise self._fail(f"{where}: expected a list of 1 to {MAX_WAYPOINTS} points")
        out = []
        for p in value:
            if (
                not isinstance(p, list)
                or len(p) != 2
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in p)
                or not all(math.isfinite(v) and abs(v) <= 1e7 for v in p)
            ):
                raise self._fail(f"{where}: {str(p)[:40]} is not a point [x, y]")
            out.append((float(p[0]), float(p[1])))
        return tuple(out)

    # ------------------------------------------------------------------ references
    def _check_refs(self, ev: TraceEvent, values: dict[str, Any]) -> None:  # noqa: C901
        if isinstance(ev, RunStart):
            self._check_start(ev)
            self.start = ev
            self.last_t = ev.t
            return
        start = self.start
        assert start is not None
        kind = ev.kind
        if ev.t < self.last_t:
            raise self._fail(f"{kind}: t={ev.t:g} is before the previous record's {self.last_t:g}")
        if ev.t > start.horizon_s + 1e-3:
            raise self._fail(f"{kind}: t={ev.t:g} is after the horizon {start.horizon_s:g}")
        self.last_t = ev.t
        robot = values.get("robot")
        if robot is not None and robot >= start.robots:
            raise self._fail(f"{kind}.robot: no robot {robot} (the run has {start.robots})")
        priority = values.get("priority")
        if priority is not None and not 1 <= priority <= start.levels:
            raise self._fail(f"{kind}.priority: {priority} outside 1..{start.levels}")
        if kind in ("task_arrived", "task_carried"):
            if ev.task in self.tasks:  # type: ignore[attr-defined]
                raise self._fail(f"{kind}.task: task {ev.task} arrives twice")  # type: ignore[attr-defined]
            self.tasks.add(ev.task)  # type: ignore[attr-defined]
        else:
            for name in ("task", "by_task"):
                tid = values.get(name)
                if tid is not None and tid not in self.tasks:
                    raise self._fail(f"{kind}.{name}: task {tid} never arrived")
        if kind == "leg_start" and values["purpose"] not in _PURPOSES:
            raise self._fail(
                f"leg_start.purpose: {values['purpose'][:40]!r}, expected task or dock"
            )
        if kind == "task_carried" and values["state"] not in _TASK_STATES:
            raise self._fail(f"task_carried.state: {values['state'][:40]!r} is not an open state")
        if (
            kind in ("charge_start", "charge_end")
            and values["battery_wh"] > start.battery_wh * (1 + 1e-6) + 1e-3
        ):
            raise self._fail(f"{kind}.battery_wh: above the capacity {start.battery_wh:g}")
        if isinstance(ev, LegStart) and ev.speed_mps <= 0:
            raise self._fail("leg_start.speed_mps: not positive")

    def _check_start(self, ev: RunStart) -> None:
        if not 1 <= ev.robots <= MAX_ROBOTS:
            raise self._fail(f"run_start.robots: {ev.robots} outside 1..{MAX_ROBOTS}")
        if not 1 <= ev.levels <= MAX_LEVELS:
            raise self._fail(f"run_start.levels: {ev.levels} outside 1..{MAX_LEVELS}")
        if not ev.battery_wh > 0:
            raise self._fail("run_start.battery_wh: not positive")
        if not ev.slot_s >= 1e-3:
            raise self._fail(f"run_start.slot_s: {ev.slot_s:g} is below 0.001 s")
        if not ev.horizon_s > 0 or ev.horizon_s < ev.t:
            raise self._fail(f"run_start.horizon_s: {ev.horizon_s:g} is not after t={ev.t:g}")
        if ev.trace_format not in (1, TRACE_FORMAT):
            raise self._fail(
                f"run_start.trace_format: {ev.trace_format}, this reader knows 1..{TRACE_FORMAT}"
            )
        self.version = ev.trace_format
        if ev.scenario_digest and not _is_hex64(ev.scenario_digest):
            raise self._fail("run_start.scenario_digest: not a SHA-256 hex digest")

    def _check_digest(self, ev: RunEnd) -> None:
        if not ev.trace_digest:
            if self.version == TRACE_FORMAT:
                self.notes.append("run_end carries no trace digest: the trace is not self-checked")
            return
        if not _is_hex64(ev.trace_digest):
            raise self._fail("run_end.trace_digest: not a SHA-256 hex digest")
        if ev.trace_digest != self._hash.hexdigest():
            raise self._fail(
                "run_end.trace_digest does not match the lines before it "
                "(a line was dropped, added or edited)"
            )

    # ------------------------------------------------------------------ end of file
    def finish(self) -> None:
        """Call at the end of the file: an empty trace is an error; notes for what is missing."""
        if self.start is None:
            raise TraceError(f"{self.source}: no records (expected run_start first)")
        if self.version == 1:
            self.notes.append(
                f"{self.source}: trace format 1 (no version, allocator or digests): "
                "its records are checked, but it cannot check itself"
            )
        elif not self.ended:
            self.notes.append(
                f"{self.source}: no run_end (the run stopped at t={self.last_t:g}): "
                "the trace's digest is not checked"
            )


def _is_hex64(text: str) -> bool:
    return len(text) == 64 and all(c in "0123456789abcdef" for c in text)
