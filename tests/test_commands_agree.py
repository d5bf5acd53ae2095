"""Every command line of the project agrees (issue 16): one set of scenario options with the
same help, every option with a help text naming its default, no reStructuredText markup in
--help, --verbose and --quiet everywhere, and argparse errors as one ``error:`` line with exit
status 2, like every other bad input."""

from __future__ import annotations

import argparse
import re

import pytest

from agents.evaluate import build_parser as evaluate_parser
from agents.experiments.__main__ import build_parser as experiments_parser
from desim.cli import _parser as scenario_parser
from desim.fleet.cli import _parser as fleet_parser
from planning.cli import _parser as planning_parser
from web_viewer.cli import _parser as viewer_parser

SCENARIO_OPTIONS = ("--scenario", "--horizon-slots", "--robots", "--rate", "--set")


def _subparsers(p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in p._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _commands() -> dict[str, argparse.ArgumentParser]:
    out = {
        "desim.scenario": scenario_parser(),
        "agents.evaluate": evaluate_parser(),
        "agents.experiments": experiments_parser(),
        "web_viewer": viewer_parser(),
    }
    from agents import dqn, ppo
    from agents.train import _parser as train_parser

    out["agents.train ppo"] = train_parser(ppo.Args)
    out["agents.train dqn"] = train_parser(dqn.Args)
    for name, root in (("desim.fleet", fleet_parser()), ("planning", planning_parser())):
        for sub, p in _subparsers(root).items():
            out[f"{name} {sub}"] = p
    return out


COMMANDS = _commands()
RUNS_A_SCENARIO = [
    "desim.scenario",
    "agents.evaluate",
    "web_viewer",
    "desim.fleet master",
    "desim.fleet emulate",
    "desim.fleet demo",
]


def _options(p: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {s: a for a in p._actions for s in a.option_strings if s.startswith("--")}


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_has_help_naming_its_default(name):
    p = COMMANDS[name]
    formatter = p._get_formatter()
    for action in p._actions:
        if isinstance(action, argparse._HelpAction | argparse._SubParsersAction):
            continue
        assert action.help, f"{name} {action.option_strings or action.dest}: no help"
        text = formatter._expand_help(action)
        default = action.default
        trivial = (
            default is None
            or isinstance(default, bool)
            or default in ([], 0)
            and (action.nargs == 0 or isinstance(default, list))
        )
        if action.option_strings and not trivial:
            assert "default" in text, f"{name} {action.option_strings}: {text!r}"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_help_has_no_markup_and_logging_options(name):
    text = COMMANDS[name].format_help()
    assert "``" not in text and not re.search(r":(class|mod|func|meth):`", text), text
    options = _options(COMMANDS[name])
    assert "--verbose" in options and "--quiet" in options, name


@pytest.mark.parametrize("name", RUNS_A_SCENARIO)
def test_one_set_of_scenario_options(name):
    reference = _options(COMMANDS["desim.scenario"])
    options = _options(COMMANDS[name])
    for option in SCENARIO_OPTIONS:
        assert option in options, f"{name} has no {option}"
        if option != "--scenario":  # its default differs (the viewer: the trace's)
            assert options[option].help == reference[option].help, (name, option)
            assert options[option].type == reference[option].type, (name, option)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_an_argparse_error_is_one_line_and_exit_2(name, capsys):
    with pytest.raises(SystemExit) as exc:
        COMMANDS[name].parse_args(["--no-such-option"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err


def test_the_readme_commands_section_lists_every_option():
    from pathlib import Path

    readme = (Path(__file__).parents[1] / "README.md").read_text(encoding="utf-8")
    section = readme.split("\n## Commands\n", 1)[1].split("\n## ", 1)[0]
    flat = " ".join(section.split())
    assert "[scenario options]" in flat
    for option in (*SCENARIO_OPTIONS, "--verbose", "--quiet"):
        assert f"`{option}" in flat or f"[{option}" in flat, option
    for name in ("desim.scenario", "agents.evaluate", "web_viewer", "agents.experiments"):
        for option in _options(COMMANDS[name]):
            if option in ("--help", "--verbose", "--quiet", *SCENARIO_OPTIONS):
                continue
            assert re.search(rf"{re.escape(option)}\b", flat), f"README lacks {name} {option}"


@pytest.mark.parametrize("name", ["agents.train ppo", "agents.train dqn"])
def test_train_takes_the_scenario_options_too(name):
    # its flags come from the trainer's Args (one source of train flags), so their help is the
    # field's own; the options themselves are the same set
    options = _options(COMMANDS[name])
    assert all(option in options for option in SCENARIO_OPTIONS), sorted(options)
