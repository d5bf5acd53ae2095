"""Allocator parameters as data (agents/params.py): one source of defaults, checked values,
``--policy-set`` on the command line, recorded in the trace and the listing."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import json

import pytest

import agents.registry as registry
from desim.cli import main
from desim.errors import PolicyError
from desim.policy import available_policies, make_policy, policy_changes
from desim.trace import read_trace
from tests.desim.helpers import tiny


@pytest.mark.parametrize("entry", registry.ALLOCATORS, ids=lambda e: e[0])
def test_the_constructor_defaults_are_the_parameters_defaults(entry):
    name, _, target, params = entry
    if params is None:
        return
    module, _, cls = target.partition(":")
    signature = inspect.signature(getattr(importlib.import_module(module), cls))
    defaults = dataclasses.asdict(type(params)())
    for key, value in defaults.items():
        assert signature.parameters[key].default == value, (name, key)


def test_make_policy_passes_changed_parameters_and_reads_strings_as_their_types():
    sc = tiny()
    policy = make_policy("lookahead", sc, k="3", horizon_s="900", nearest="false")
    assert (policy.k, policy.horizon_s, policy.nearest) == (3, 900.0, False)
    assert make_policy("lookahead", sc).nearest is True  # the registered default
    assert make_policy("auction", sc, max_tasks="none").max_tasks is None
    assert policy_changes("ly", {"charge_below_frac": "None"}) == {"charge_below_frac": None}


@pytest.mark.parametrize(
    ("name", "params", "says"),
    [
        ("lookahead", {"kk": "1"}, "has no parameter 'kk'"),
        ("lookahead", {"k": "zero"}, "'zero' is not an integer"),
        ("lookahead", {"k": "0"}, "k: 0 must be at least 1"),
        ("ga", {"elite": 20}, "elite: 20 must be below population 20"),
        ("auction", {"insertion": "middle"}, "insertion: 'middle'"),
        ("greedy", {"k": 1}, "takes no parameters"),
    ],
)
def test_a_bad_parameter_is_one_policy_error_naming_it(name, params, says):
    with pytest.raises(PolicyError, match="--policy-set") as err:
        make_policy(name, tiny(), **params)
    assert says in str(err.value)


def test_every_parametrised_allocator_lists_its_defaults():
    listed = available_policies()
    assert listed["routing"].parameters()["solution_limit"] == 60
    assert listed["pso"].parameters()["particles"] == 20
    assert listed["dtppo-lookahead"].parameters()["base"] == "dtppo"
    assert listed["greedy"].parameters() == {}


def test_policy_set_changes_the_run_and_names_itself_in_the_trace(tmp_path, capsys):
    argv = ["--scenario", "tiny", "--seed", "1", "--policy", "ly", "--json"]
    assert main(argv) == 0
    plain = json.loads(capsys.readouterr().out)
    trace = tmp_path / "t.jsonl"
    assert main([*argv, "--policy-set", "lookahead_s=30", "--trace", str(trace)]) == 0
    changed = json.loads(capsys.readouterr().out)
    assert "policy_params" not in plain and changed["policy_params"] == {"lookahead_s": 30.0}
    assert changed["digest"] != plain["digest"]
    assert next(iter(read_trace(trace))).allocator == "ly lookahead_s=30.0"


def test_policy_set_errors_are_one_line_and_exit_2(capsys):
    assert main(["--scenario", "tiny", "--policy", "ly", "--policy-set", "x=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --policy-set x:") and len(err.splitlines()) == 1
