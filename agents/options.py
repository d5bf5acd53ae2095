"""Training arguments as data: each field of a trainer's ``Args`` dataclass carries its help,
range and choices in its field metadata (:func:`option`), so one definition gives the
library's checks (:func:`check_fields`, run by ``Args.__post_init__``) and the command line's
flags (:func:`add_flags`, :func:`parse_into`; :mod:`agents.train`, :mod:`agents.imitation`).

A flag is the field's name with dashes (``total_steps`` -> ``--total-steps``) unless the
metadata names another (``overrides`` -> ``--set FIELD=VALUE``); a boolean field gives a pair
(``--progress`` / ``--no-progress``). A flag that is not given leaves the dataclass default, so
the defaults live in the dataclass only. Any value outside a field's type or range is one
:class:`ArgsError` naming the field, which the command line reports as ``error: --flag: ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import types
from collections.abc import Iterable, Sequence
from typing import Any, Union, get_args, get_origin, get_type_hints

from desim.options import parse_sets as desim_parse_sets

__all__ = [
    "ArgsError",
    "UsageError",
    "add_flags",
    "check_fields",
    "flag_of",
    "given_fields",
    "option",
    "parse_into",
    "parse_sets",
]


class ArgsError(ValueError):
    """A training argument outside its field's type, range or choices (``field``: its name)."""

    def __init__(self, field: str, problem: str):
        super().__init__(f"{field}: {problem}")
        self.field, self.problem = field, problem


class UsageError(ValueError):
    """Bad command-line input; its message is the text after ``error: ``, naming the flag."""


def option(
    default: Any = dataclasses.MISSING,
    help: str = "",  # noqa: A002 - argparse's own name for it
    *,
    factory: Any = None,
    low: float | None = None,
    high: float | None = None,
    choices: Iterable[str] | None = None,
    multiple_of: int | None = None,
    none: str | None = None,
    flag: str | None = None,
    metavar: str | None = None,
) -> Any:
    """A dataclass field with its help and checks: ``low`` / ``high`` inclusive bounds,
    ``choices`` the allowed strings, ``multiple_of`` for whole numbers, ``none`` what a None
    default means (shown as the default in ``--help``), ``flag`` another flag name."""
    meta = {
        "help": help,
        "low": low,
        "high": high,
        "choices": tuple(choices) if choices is not None else None,
        "multiple_of": multiple_of,
        "none": none,
        "flag": flag,
        "metavar": metavar,
    }
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _unwrap(hint: Any) -> tuple[Any, bool]:
    """(the type, whether None is allowed) of ``X`` or ``X | None``."""
    if get_origin(hint) in (Union, types.UnionType):
        rest = [a for a in get_args(hint) if a is not type(None)]
        if len(rest) == 1:
            return rest[0], True
    return hint, False


def _type_problem(kind: Any, value: Any) -> str | None:
    if kind is bool:
        return None if isinstance(value, bool) else f"{value!r}: not true or false"
    if kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
        return None if ok else f"{value!r}: not a whole number"
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            return f"{value!r}: not a number"
        return None if math.isfinite(value) else f"{value!r}: not a finite number"
    if kind is str:
        return None if isinstance(value, str) else f"{value!r}: not a string"
    if get_origin(kind) is dict:
        ok = isinstance(value, dict) and all(isinstance(k, str) for k in value)
        return None if ok else f"{value!r}: not a mapping of field names to values"
    return None


def _problem(hint: Any, meta: Any, value: Any) -> str | None:
    """What is wrong with ``value`` for a field of type ``hint`` and metadata ``meta``."""
    kind, optional = _unwrap(hint)
    if value is None:
        return None if optional else "None: a value is required"
    problem = _type_problem(kind, value)
    if problem is not None or kind is bool:
        return problem
    choices, low, high = meta.get("choices"), meta.get("low"), meta.get("high")
    if choices is not None and value not in choices:
        return f"{value!r}: must be one of {', '.join(choices)}"
    if low is not None and not value >= low:
        return f"{value!r}: must be at least {low}"
    if high is not None and not value <= high:
        return f"{value!r}: must be at most {high}"
    step = meta.get("multiple_of")
    if step is not None and value % step:
        return f"{value!r}: must be a multiple of {step}"
    return None


def check_fields(args: Any) -> None:
    """Raise :class:`ArgsError` for the first field of the dataclass ``args`` outside its
    type, range or choices."""
    hints = get_type_hints(type(args))
    for f in dataclasses.fields(args):
        problem = _problem(hints[f.name], f.metadata, getattr(args, f.name))
        if problem is not None:
            raise ArgsError(f.name, problem)


def flag_of(f: dataclasses.Field) -> str:
    """The command-line flag of a field."""
    return "--" + (f.metadata.get("flag") or f.name.replace("_", "-"))


def _default_text(f: dataclasses.Field) -> str:
    if f.default_factory is not dataclasses.MISSING:
        return "none"
    if f.default is None:
        return f.metadata.get("none") or "none"
    if isinstance(f.default, bool):
        return "on" if f.default else "off"
    return str(f.default)


_METAVARS = {int: "N", float: "X"}


def add_flags(parser: argparse.ArgumentParser, cls: type, skip: Sequence[str] = ()) -> None:
    """One flag per field of the dataclass ``cls`` (not those in ``skip``), each with its help
    and default; a flag not given is absent from the parsed namespace."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        kind, _ = _unwrap(hints[f.name])
        text = f"{f.metadata.get('help', '')} (default: {_default_text(f)})".lstrip()
        common: dict[str, Any] = {"dest": f.name, "default": argparse.SUPPRESS, "help": text}
        if kind is bool:
            parser.add_argument(flag_of(f), action=argparse.BooleanOptionalAction, **common)
        elif get_origin(kind) is dict:
            metavar = f.metadata.get("metavar") or "FIELD=VALUE"
            parser.add_argument(flag_of(f), action="append", metavar=metavar, **common)
        else:
            choices = f.metadata.get("choices")
            metavar = f.metadata.get("metavar") or (
                "{" + ",".join(choices) + "}" if choices else _METAVARS.get(kind, "TEXT")
            )
            parser.add_argument(flag_of(f), metavar=metavar, **common)


def _convert(kind: Any, optional: bool, text: str) -> Any:
    if optional and text.lower() == "none":
        return None
    if kind is int:
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"{text!r}: not a whole number") from None
    if kind is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{text!r}: not a number") from None
    return text


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """['lyapunov.v=10', 'tasks.preempt=true'] -> {'lyapunov.v': 10, 'tasks.preempt': True}
    (desim's rule; a malformed item raises a ValueError that the caller names the flag of)."""
    return desim_parse_sets(items, option=None)


def given_fields(namespace: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The fields given on the command line, converted to their types (``--set`` items to a
    mapping); raises :class:`ArgsError` naming the field whose text does not convert."""
    hints = get_type_hints(cls)
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not hasattr(namespace, f.name):
            continue
        raw = getattr(namespace, f.name)
        kind, optional = _unwrap(hints[f.name])
        try:
            if kind is bool:
                out[f.name] = raw
            elif get_origin(kind) is dict:
                out[f.name] = parse_sets(raw)
            else:
                out[f.name] = _convert(kind, optional, raw)
        except ValueError as err:
            raise ArgsError(f.name, str(err)) from None
    return out


def parse_into(parser: argparse.ArgumentParser, cls: type, argv: Sequence[str]) -> Any:
    """The ``cls`` instance of the flags in ``argv`` (``parser`` holds :func:`add_flags` of
    ``cls``); a value outside its field's type or range raises :class:`UsageError` naming the
    flag."""
    namespace = parser.parse_args(argv)
    try:
        return cls(**given_fields(namespace, cls))
    except ArgsError as err:
        field = next(f for f in dataclasses.fields(cls) if f.name == err.field)
        raise UsageError(f"{flag_of(field)}: {err.problem}") from None
