"""The event trace: typed frozen records, canonical JSONL, a digest (docs/ARCHITECTURE.md habit 6).

Every record has the simulated time ``t`` (s) and a kind name (``event`` in JSON). Canonical
JSONL: one JSON object a line, keys sorted, no spaces, times (``t`` and fields ending in ``_t``
or ``_s``) rounded to milliseconds and other floats to 6 decimals. The digest is the SHA-256 of
those bytes, so equal digests mean byte-identical traces.

The :class:`Recorder` keeps records in memory (``keep=True``), streams them to a file, and
feeds listeners (the online metrics fold, the twin, the viewer) - any combination.

Format version 2 (:data:`TRACE_FORMAT`): ``run_start`` carries ``trace_format``, the
``allocator``'s name (as the caller told the recorder; empty if it did not) and the
``scenario_digest`` (:func:`desim.scenario.scenario_digest`); the final ``run_end`` carries
``trace_digest``, the SHA-256 of every line before it, so a trace checks itself.
:func:`read_trace` validates every record (:mod:`desim.trace_check`) and raises
:class:`~desim.errors.TraceError` naming the line; a version-1 trace (no ``trace_format``)
still reads, with a note.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import typing
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, fields
from pathlib import Path as FsPath
from typing import IO, Any, ClassVar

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
    "Recorder",
    "Repaired",
    "Requeued",
    "RunEnd",
    "RunStart",
    "Sync",
    "TaskArrived",
    "TaskCarried",
    "TraceEvent",
    "canonical_line",
    "digest_of",
    "read_trace",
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


def _digits(name: str) -> int:
    """Decimals a float field is written with: times (``t``, ``*_t``, ``*_s``) to ms."""
    return 3 if name == "t" or name.endswith("_t") or name.endswith("_s") else 6


def _round(name: str, value: Any) -> Any:
    return _rounded(value, _digits(name))


def _rounded(value: Any, digits: int) -> Any:
    if isinstance(value, float):
        return round(value, digits)
    if isinstance(value, tuple):
        return [_rounded(v, digits) for v in value]
    return value


def _reference_line(event: TraceEvent) -> str:
    """:func:`canonical_line` by ``json.dumps`` of the rounded record (the definition; the
    fast writer below must give the same bytes, tests/desim/test_trace_format.py)."""
    obj: dict[str, Any] = {"event": event.kind}
    for name in _FIELD_NAMES[type(event)]:
        obj[name] = _round(name, getattr(event, name))
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


_float_repr = float.__repr__
_int_repr = int.__repr__
_quote = json.encoder.encode_basestring_ascii  # what json.dumps writes a str with (ASCII)


def _json_value(value: Any, digits: int) -> str:
    """One field value as ``json.dumps`` writes its rounded form (floats rounded to
    ``digits``, tuples as lists of rounded items, anything else through json itself)."""
    kind = type(value)
    if kind is float:
        value = round(value, digits)
        if value - value != 0.0:  # inf or nan: json.dumps(allow_nan=False) refuses them too
            raise ValueError(f"Out of range float values are not JSON compliant: {value!r}")
        return _float_repr(value)
    if kind is int:
        return _int_repr(value)
    if kind is tuple:
        return "[" + ",".join([_json_item(v, digits) for v in value]) + "]"
    if kind is str:
        return _quote(value)
    if value is None:
        return "null"
    if kind is bool:
        return "true" if value else "false"
    # anything else (subclasses, lists): as the definition writes it
    return json.dumps(
        _rounded(value, digits), sort_keys=True, separators=(",", ":"), allow_nan=False
    )


def _json_item(value: Any, digits: int) -> str:
    """An item of a tuple: a pair of floats (a waypoint) written at once, else as a value."""
    if type(value) is tuple and len(value) == 2:
        x, y = value
        if type(x) is float and type(y) is float:
            x, y = round(x, digits), round(y, digits)
            if x - x == 0.0 and y - y == 0.0:  # finite (else the error below)
                return "[" + _float_repr(x) + "," + _float_repr(y) + "]"
    return _json_value(value, digits)


def _line_layout(cls: type[TraceEvent]) -> tuple[str, tuple[tuple[str, str, int], ...]]:
    """How a record of ``cls`` is written: its keys in sorted order (``event`` among them),
    each with the text before its value, its field name and the decimals of its floats."""
    keys = sorted((*_FIELD_NAMES[cls], "event"))
    parts = []
    for i, key in enumerate(keys):
        lead = ("{" if i == 0 else ",") + _quote(key) + ":"
        parts.append((lead, key, _digits(key)))
    return _quote(cls.kind), tuple(parts)


_LAYOUT = {cls: _line_layout(cls) for cls in EVENT_TYPES.values()}


def _generic_line(event: TraceEvent) -> str:
    """:func:`canonical_line` field by field, for any value of any field (the fallback of
    the generated writers below when a value is not of its field's declared type)."""
    kind, parts = _LAYOUT[type(event)]
    out = []
    for lead, name, digits in parts:
        out.append(lead)
        out.append(kind if name == "event" else _json_value(getattr(event, name), digits))
    out.append("}")
    return "".join(out)


# The text of a rounded float, remembered by value for each number of decimals: a run writes
# the same coordinates (cell centres), nominal times and instants (several records at one
# ``t``) again and again, and ``round`` + ``repr`` cost two decimal conversions each. Zeros are
# never remembered (0.0 and -0.0 are equal keys but are written "0.0" and "-0.0"); a memo is
# emptied once it holds _MEMO_SIZE texts, so memory stays flat over a long run.
_MEMO_SIZE = 4096
_MEMOS: dict[int, dict[float, str]] = {3: {}, 6: {}}


# Below these magnitudes '%.<d>f' of a float, trailing zeros stripped, is its
# repr(round(value, d)): one correctly rounded decimal conversion instead of two (round's and
# repr's) and a parse. Both round the exact binary value to d decimals the same way (CPython's
# dtoa, mode 3); the result D has at most 15 significant digits below these bounds, and a
# decimal of at most 15 digits is the shortest string that reads back as the double nearest to
# it (no two such decimals read back as the same double), so repr writes D. From 1e-4 up repr
# writes no exponent, and a value that rounds to zero is "0.0" or "-0.0" both ways.
_PLAIN_BELOW = {3: 1e12, 6: 1e9}
_FIXED = {3: "%.3f", 6: "%.6f"}


def _float_text(value: float, digits: int) -> str:
    """``repr(round(value, digits))`` of a float, remembered (a miss of the memo lookups
    that the generated writers inline)."""
    if 1e-4 <= abs(value) < _PLAIN_BELOW[digits] or value == 0.0:
        text = (_FIXED[digits] % value).rstrip("0")
        if text[-1] == ".":
            text += "0"
    else:  # round + repr, and inf or nan refused as json.dumps refuses them
        text = _json_value(value, digits)
    if value != 0.0:
        memo = _MEMOS[digits]
        if len(memo) >= _MEMO_SIZE:
            memo.clear()
        memo[value] = text
    return text


# The text of a waypoint (x, y), remembered by the pair as the float texts are (cell centres
# repeat); pairs with a zero are not remembered (0.0 == -0.0, see above)
_PAIRS: dict[int, dict[tuple[float, float], str]] = {3: {}, 6: {}}


def _waypoints_text(value: tuple[Any, ...], digits: int) -> str:
    """A tuple of (x, y) float pairs as json.dumps writes its rounded form (else generic)."""
    memo = _MEMOS[digits]
    get = memo.get
    pairs = _PAIRS[digits]
    out = []
    for pair in value:
        if type(pair) is not tuple or len(pair) != 2:
            return _json_value(value, digits)
        x, y = pair
        if type(x) is not float or type(y) is not float:
            return _json_value(value, digits)
        text = pairs.get(pair)
        if text is None:
            text = (
                "["
                + (get(x) or _float_text(x, digits))
                + ","
                + (get(y) or _float_text(y, digits))
                + "]"
            )
            if x != 0.0 and y != 0.0:
                if len(pairs) >= _MEMO_SIZE:
                    pairs.clear()
                pairs[pair] = text
        out.append(text)
    return "[" + ",".join(out) + "]"


def _field_code(name: str, hint: Any) -> tuple[str | None, list[str], str]:
    """How a generated writer handles one field of declared type ``hint``: the test that the
    value has that type (None: no test), the statements that turn it into text ``_<name>``
    (memo lookups for floats), and the expression of that text."""
    d = _digits(name)
    v, out = name, f"_{name}"
    memo = f"_m{d}"
    if hint is float:
        return (
            f"type({v}) is float",
            [f"{out} = {memo}.get({v}) or _ft({v}, {d})"],
            out,
        )
    if hint == float | None:
        return (
            f"({v} is None or type({v}) is float)",
            [f"{out} = 'null' if {v} is None else ({memo}.get({v}) or _ft({v}, {d}))"],
            out,
        )
    if hint is int:
        return f"type({v}) is int", [], f"_ir({v})"
    if hint == int | None:
        return f"({v} is None or type({v}) is int)", [], f"('null' if {v} is None else _ir({v}))"
    if hint is bool:
        return f"type({v}) is bool", [], f"('true' if {v} else 'false')"
    if hint is str:
        return f"type({v}) is str", [], f"_q({v})"
    if typing.get_origin(hint) is tuple:
        return f"type({v}) is tuple", [], f"_wp({v}, {d})"
    raise TypeError(f"trace writer: no code for field {name!r} of type {hint!r}")


def _make_writer(cls: type[TraceEvent]) -> Callable[[TraceEvent], str]:
    """A writer of ``cls`` records generated from its field types: the bytes of
    :func:`_generic_line` (tests/desim/test_trace_format.py) in one function, without a loop,
    a dispatch on types or a call per field. A value not of its declared type (an int in a
    float field, a numpy scalar) sends the record to :func:`_generic_line`."""
    hints = typing.get_type_hints(cls)
    keys = sorted((*_FIELD_NAMES[cls], "event"))
    tests, body, pieces = [], [], []
    for i, key in enumerate(keys):
        lead = ("{" if i == 0 else ",") + _quote(key) + ":"
        if key == "event":
            pieces.append(repr(lead + _quote(cls.kind)))
            continue
        test, statements, text = _field_code(key, hints[key])
        if test is not None:
            tests.append(test)
        body += statements
        pieces += [repr(lead), text]
    pieces.append(repr("}"))
    src = ["def write(ev):"]
    src += [f"    {key} = ev.{key}" for key in keys if key != "event"]
    src.append(f"    if not ({' and '.join(tests) or 'True'}):")
    src.append("        return _generic(ev)")
    src += [f"    {line}" for line in body]
    src.append(f"    return ''.join(({', '.join(pieces)},))")
    scope: dict[str, Any] = {
        "_generic": _generic_line,
        "_ft": _float_text,
        "_wp": _waypoints_text,
        "_m3": _MEMOS[3],
        "_m6": _MEMOS[6],
        "_ir": _int_repr,
        "_q": _quote,
    }
    exec(compile("\n".join(src), f"<trace writer of {cls.__name__}>", "exec"), scope)  # noqa: S102
    return scope["write"]


_WRITERS: dict[type, Callable[[TraceEvent], str]] = {
    cls: _make_writer(cls) for cls in EVENT_TYPES.values()
}


def canonical_line(event: TraceEvent) -> str:
    """One canonical JSON line (no newline) of a record: ``json.dumps`` of the record with
    sorted keys and rounded floats (:func:`_reference_line`), by the writer generated for
    its kind (any other subclass of a record kind field by field)."""
    write = _WRITERS.get(type(event))
    return write(event) if write is not None else _generic_line(event)


def read_trace(path: str | FsPath, check: Any = None) -> Iterator[TraceEvent]:
    """Stream the records of a JSONL trace file, each validated (see :mod:`desim.trace_check`);
    a bad line raises TraceError (a ValueError) naming file and line. ``check``: a
    :class:`desim.trace_check.TraceCheck` to use (its ``notes`` and ``version`` tell what it
    found, e.g. that the trace is of format 1)."""
    from desim.trace_check import TraceCheck

    check = TraceCheck(str(path)) if check is None else check
    with open(path, encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, 1):
            if not line.strip():
                continue
            yield check.feed(line, lineno)
    check.finish()


def digest_of(events: Iterable[TraceEvent]) -> str:
    """SHA-256 hex digest of the canonical JSONL of ``events``."""
    h = hashlib.sha256()
    for ev in events:
        h.update(canonical_line(ev).encode())
        h.update(b"\n")
    return h.hexdigest()


class Recorder:
    """Receives every record of a run; keeps, streams and forwards them.

    ``keep``: hold the records in ``events`` (for metrics, tests). ``path``: stream canonical
    JSONL to that file (flushed on :meth:`close`). ``digest``: keep a running SHA-256.
    Listeners are called with each record as it is emitted.
    """

    _BATCH = 256  # lines written and hashed at a time

    def __init__(
        self,
        keep: bool = True,
        path: str | FsPath | None = None,
        digest: bool = True,
        allocator: str = "",
    ):
        self.keep = keep
        self.allocator = allocator  # written into run_start (trace format 2)
        self.events: list[TraceEvent] = []
        self.count = 0
        self._listeners: list[Callable[[TraceEvent], None]] = []
        # kept open for the whole run (streamed), closed by close()
        self._fh: IO[str] | None = open(path, "w", encoding="utf-8") if path else None  # noqa: SIM115
        self._hash = hashlib.sha256() if digest else None
        # lines written and hashed a batch at a time (one write and one hash update per
        # _BATCH lines instead of one of each per line); flush() empties it
        self._lines: list[str] | None = [] if path or digest else None

    def listen(self, fn: Callable[[TraceEvent], None]) -> None:
        """Call ``fn(record)`` for every record from now on."""
        self._listeners.append(fn)

    def unlisten(self, fn: Callable[[TraceEvent], None]) -> None:
        """Stop calling ``fn`` (no error if it was not listening)."""
        if fn in self._listeners:
            self._listeners.remove(fn)

    def emit(self, event: TraceEvent) -> None:
        kind = type(event)
        write = _WRITERS.get(kind)
        if write is not None and kind is not RunStart and kind is not RunEnd:
            pass  # the common case: a record kind that is neither the first nor the last
        elif isinstance(event, RunStart) and self.allocator and not event.allocator:
            event = dataclasses.replace(event, allocator=self.allocator)
        elif (
            isinstance(event, RunEnd)
            and not event.trace_digest
            and (self._hash is not None or self.keep)
        ):
            event = dataclasses.replace(event, trace_digest=self.digest())
        self.count += 1
        if self.keep:
            self.events.append(event)
        lines = self._lines
        if lines is not None:
            # canonical_line(event), inline (event may have been replaced above: same type)
            lines.append(write(event) if write is not None else _generic_line(event))
            if len(lines) >= self._BATCH:
                self.flush()
        for fn in self._listeners:
            fn(event)

    def flush(self) -> None:
        """Write and hash the lines emitted since the last flush (the file stays open)."""
        lines = self._lines
        if not lines:
            return
        text = "\n".join(lines) + "\n"
        lines.clear()
        if self._fh is not None:
            self._fh.write(text)
        if self._hash is not None:
            self._hash.update(text.encode())

    def digest(self) -> str:
        """Digest of everything emitted so far (requires ``digest=True``)."""
        if self._hash is None:
            return digest_of(self.events)
        self.flush()
        return self._hash.hexdigest()

    def close(self) -> None:
        self.flush()
        if self._fh is not None:
            self._fh.close()
            self._fh = None


if __name__ == "__main__":  # python -m desim.trace plot TRACE
    from desim.plot import trace_main

    raise SystemExit(trace_main())
