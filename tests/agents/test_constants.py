"""The named defaults of issue 27 item 7: one charge threshold, one set-observation width."""

from __future__ import annotations

import ast
import dataclasses
import inspect
from pathlib import Path

import agents
from agents import dqn, generalist, imitation, params, ppo
from agents.env import StationEnv
from agents.params import CHARGE_BELOW_FRAC
from agents.set_obs import MAX_ROBOTS
from agents.vec import EnvSpec


def _default(cls, name):
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def test_every_charge_threshold_default_is_the_one_constant():
    # ``is``: a literal 0.8 written in another module is another float object
    sig = inspect.signature(StationEnv.__init__).parameters
    defaults = [
        sig["charge_below_frac"].default,
        _default(EnvSpec, "charge_below_frac"),
        _default(ppo.Args, "charge_below_frac"),
        _default(dqn.Args, "charge_below_frac"),
        _default(generalist.GeneralistArgs, "charge_below_frac"),
    ]
    defaults += [
        _default(cls, "charge_below_frac")
        for cls in vars(params).values()
        if dataclasses.is_dataclass(cls) and "charge_below_frac" in cls.__dataclass_fields__
    ]
    assert len(defaults) >= 6 and all(d is CHARGE_BELOW_FRAC for d in defaults), defaults


def _literal_robot_rows() -> list[str]:
    """Where agents/ writes a number as a ``max_robots`` default (a field, an argument, a
    ``getattr`` fallback)."""
    found = []
    for path in sorted(Path(agents.__file__).parent.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            values: list[ast.expr] = []
            if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "max_robots":
                value = node.value
                values.append(
                    value.args[0] if isinstance(value, ast.Call) and value.args else value
                )
            elif isinstance(node, ast.arguments):
                named = node.args[len(node.args) - len(node.defaults) :] + node.kwonlyargs
                pairs = zip(named, node.defaults + node.kw_defaults, strict=False)
                values += [d for a, d in pairs if a.arg == "max_robots" and d is not None]
            elif (
                isinstance(node, ast.Call)
                and getattr(node.func, "id", "") == "getattr"
                and len(node.args) == 3
                and getattr(node.args[1], "value", "") == "max_robots"
            ):
                values.append(node.args[2])
            found += [f"{path.name}:{v.lineno}" for v in values if isinstance(v, ast.Constant)]
    return found


def test_every_robot_rows_default_is_the_one_constant():
    assert _literal_robot_rows() == []
    sig = inspect.signature(StationEnv.__init__).parameters
    defaults = [
        sig["max_robots"].default,
        _default(EnvSpec, "max_robots"),
        _default(ppo.Args, "max_robots"),
        _default(imitation.ImitationArgs, "max_robots"),
    ]
    assert all(d is MAX_ROBOTS for d in defaults), defaults
