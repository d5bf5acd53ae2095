"""Canonical JSON lines of trace records: the definition (:func:`_reference_line`: ``json.dumps``
of the rounded record, keys sorted, no spaces) and the faster writers generated from it per
record kind at import (:func:`_make_writer`), which :func:`canonical_line` uses.

Times (``t`` and fields ending in ``_t`` or ``_s``) are rounded to milliseconds, other floats
to 6 decimals. Hypothesis tests hold the writers to the definition byte for byte
(``tests/desim/test_trace_format.py``). Part of :mod:`desim.trace`, which re-exports
:func:`canonical_line`.
"""

from __future__ import annotations

import json
import typing
from collections.abc import Callable
from typing import Any

from desim.trace_records import _FIELD_NAMES, EVENT_TYPES, TraceEvent

__all__ = ["canonical_line"]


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
