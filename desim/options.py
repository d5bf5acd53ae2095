"""What every command line of the project shares: the parser, the scenario options, logging.

- :class:`CommandParser`: an argparse parser whose errors are one line ``error: ...`` with
  exit status 2 (like every other bad input), whose ``--help`` shows each option's default,
  and which gives every command ``--verbose`` / ``--quiet`` for the diagnostics that the
  project logs through the standard :mod:`logging` module.
- :func:`add_scenario_options` and :func:`scenario_from_args`: one set of scenario options
  (``--scenario``, ``--horizon-slots``, ``--robots``, ``--rate``, ``--set FIELD=VALUE``) for
  every command that runs a scenario, applied through
  :func:`desim.scenario.with_run_options`; an error names the option it came from.
"""

from __future__ import annotations

import argparse
import json
import logging
import re
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from desim.errors import ScenarioError
from desim.scenario import Scenario, load_scenario, with_overrides, with_run_options

__all__ = [
    "DEFAULT_SCENARIO",
    "CommandParser",
    "HelpFormatter",
    "add_logging_options",
    "add_policy_set_option",
    "add_scenario_options",
    "configure_logging",
    "parse_sets",
    "plain",
    "policy_sets_from_args",
    "scenario_from_args",
    "status",
]

DEFAULT_SCENARIO = "gas_station"
#: the top-level packages whose loggers --verbose and --quiet set
PACKAGES = ("planning", "desim", "agents", "web_viewer")


def plain(text: str) -> str:
    """``text`` without reStructuredText markup (``literal``, :role:`target`), for --help."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text)
    return text.replace("``", "")


class HelpFormatter(argparse.HelpFormatter):
    """Help that names each option's default (unless its text already does) and keeps the
    description's line breaks out of the way: one plain paragraph."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        # nothing to show: no default, a flag's False, an empty list, a counter's 0
        shown = not (
            default is None
            or isinstance(default, bool)
            or default == []
            or default == argparse.SUPPRESS
            or action.nargs == 0
        )
        if shown and "default" not in text and "%(default)" not in text:
            text = f"{text} (default: %(default)s)" if text else "(default: %(default)s)"
        return text


class CommandParser(argparse.ArgumentParser):
    """The argparse parser of every command: an error is one line ``error: ...`` on stderr and
    exit status 2, like every other bad input; ``--verbose`` / ``--quiet`` are added (unless
    ``logging_options=False``, for a parser whose subcommands carry them) and applied by
    :meth:`parse_args`."""

    def __init__(self, *args: Any, logging_options: bool = True, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        if isinstance(kwargs.get("description"), str):
            kwargs["description"] = plain(kwargs["description"])
        super().__init__(*args, **kwargs)
        if logging_options:
            add_logging_options(self)

    def error(self, message: str) -> NoReturn:
        """One line ``error: ... (see --help)`` on stderr and exit status 2 (no usage text)."""
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)

    def parse_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> argparse.Namespace:
        """Parse ``args`` as argparse does, then set up logging from ``-v``/``-q`` where the command has them."""
        parsed = super().parse_args(args, namespace)
        if hasattr(parsed, "verbose"):
            configure_logging(parsed.verbose, parsed.quiet)
        return parsed


def add_logging_options(p: argparse.ArgumentParser) -> None:
    """``--verbose`` (repeatable: -vv for debug) and ``--quiet``."""
    group = p.add_mutually_exclusive_group()
    group.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="log what the command does on stderr (-vv: debug detail)",
    )
    group.add_argument("-q", "--quiet", action="store_true", help="log errors only")


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is when a record is emitted (tests swap it)."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self) -> Any:
        return sys.stderr

    @stream.setter
    def stream(self, _value: Any) -> None:
        pass


_HANDLER: logging.Handler | None = None
_QUIET = False


def status(text: str) -> None:
    """Say on stderr what a command is doing before a wait that would otherwise be silent
    (loading an allocator, starting a broker, a long run); ``--quiet`` hides it."""
    if not _QUIET:
        print(text, file=sys.stderr, flush=True)


def configure_logging(verbose: int = 0, quiet: bool = False) -> None:
    """Our packages log at WARNING by default, INFO with ``-v``, DEBUG with ``-vv``, ERROR
    with ``--quiet``; other libraries at WARNING (ERROR with ``--quiet``). One handler on the
    root logger, installed once, writes ``LEVEL: logger: message`` lines to stderr."""
    global _HANDLER, _QUIET  # one handler per process, like the logging module's own
    _QUIET = quiet
    if quiet:
        level = logging.ERROR
    else:
        level = (logging.WARNING, logging.INFO)[verbose] if verbose < 2 else logging.DEBUG
    if _HANDLER is None:
        _HANDLER = _StderrHandler()
        _HANDLER.setFormatter(logging.Formatter("%(levelname)s: %(name)s: %(message)s"))
        logging.getLogger().addHandler(_HANDLER)
    _HANDLER.setLevel(min(level, logging.WARNING) if not quiet else logging.ERROR)
    for name in PACKAGES:
        logging.getLogger(name).setLevel(level)


def add_scenario_options(
    p: argparse.ArgumentParser,
    *,
    scenario_default: str | None = DEFAULT_SCENARIO,
    scenario_help: str = "built-in scenario name or TOML path",
) -> None:
    """The scenario options every command that runs a scenario takes, in one order."""
    p.add_argument("--scenario", default=scenario_default, metavar="NAME|PATH", help=scenario_help)
    p.add_argument(
        "--horizon-slots",
        type=int,
        default=None,
        metavar="T",
        help="run length in slots T (default: the scenario's)",
    )
    p.add_argument(
        "--robots",
        type=int,
        default=None,
        metavar="M",
        help="fleet size M (default: the scenario's)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=None,
        metavar="CHI",
        help="routine task rate chi, tasks per minute (default: the scenario's)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a scenario field, e.g. lyapunov.v=10 or tasks.preempt=true (repeatable; "
        "VALUE is read as JSON, else as text)",
    )


RUN_OPTIONS = ("horizon_slots", "robots", "rate")


def add_policy_set_option(p: argparse.ArgumentParser) -> None:
    """``--policy-set KEY=VALUE``, beside every ``--policy``: one of the allocator's parameters
    (``--list --json`` shows them with their defaults)."""
    p.add_argument(
        "--policy-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change a parameter of the allocator, e.g. k=3 or horizon_s=900 (repeatable; "
        "see --list --json of python -m desim.scenario for each allocator's parameters)",
    )


def policy_sets_from_args(args: argparse.Namespace) -> dict[str, str]:
    """The ``--policy-set`` items as KEY -> VALUE text (PolicyError on a malformed one)."""
    from desim.policy import parse_policy_sets

    return parse_policy_sets(getattr(args, "policy_set", None) or [])


def parse_sets(items: Sequence[str], option: str | None = "--set") -> dict[str, Any]:
    """['lyapunov.v=10', 'tasks.preempt=true'] -> {'lyapunov.v': 10, 'tasks.preempt': True};
    a malformed item raises ScenarioError naming ``option`` (None: the caller names it)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            where = f"{option}: " if option else ""
            raise ScenarioError(f"{where}'{item}' is not FIELD=VALUE")
        try:
            out[key.strip()] = json.loads(text)
        except ValueError:
            out[key.strip()] = text  # a bare string
    return out


def given_scenario_options(args: argparse.Namespace) -> list[str]:
    """The scenario options given on the command line besides ``--scenario``, as
    ``['--robots', '6', '--set', 'lyapunov.v=10', ...]`` (to pass them on)."""
    out: list[str] = []
    for key in RUN_OPTIONS:
        value = getattr(args, key, None)
        if value is not None:
            out += [f"--{key.replace('_', '-')}", str(value)]  # repr: the value exactly
    for item in getattr(args, "set", None) or []:
        out += ["--set", item]
    return out


def scenario_from_args(args: argparse.Namespace, name: str | None = None) -> Scenario:
    """The scenario the options ask for: ``--scenario`` (or ``name``) loaded, ``--set``
    applied, then ``--horizon-slots``, ``--robots``, ``--rate``. An error raises
    ScenarioError naming the option."""
    scenario = load_scenario(name if name is not None else args.scenario)
    sets = parse_sets(getattr(args, "set", None) or [])
    if sets:
        try:
            scenario = with_overrides(scenario, **sets)
        except ScenarioError as err:
            raise ScenarioError(f"--set: {err}") from None
    for key in RUN_OPTIONS:
        value = getattr(args, key, None)
        if value is None:
            continue
        try:
            scenario = with_run_options(scenario, **{key: value})
        except ScenarioError as err:
            raise ScenarioError(f"--{key.replace('_', '-')}: {err}") from None
    return scenario
