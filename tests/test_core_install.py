"""A core install (no extras) runs the plant with a classical allocator: no torch, OR-Tools,
gymnasium, viser or MQTT is imported, and the allocator registry lists every allocator,
learned ones too, without importing them (pyproject.toml's extras; agents/registry.py)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

# the modules of the extras (learning, routing, viewer, fleet), made unimportable in the child
EXTRAS = ("torch", "ortools", "gymnasium", "viser", "paho", "amqtt", "tensorboard", "matplotlib")

CHILD = """
import importlib.abc, json, runpy, sys

class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {extras!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None

sys.meta_path.insert(0, Blocked())
sys.argv = ["desim.scenario", *{argv!r}]
try:
    runpy.run_module("desim.scenario", run_name="__main__")
except SystemExit as end:
    code = end.code
else:
    code = 0
print(json.dumps({{"code": code, "modules": sorted(sys.modules)}}), file=sys.stderr)
"""


def _run_without_extras(*argv: str, block: bool = True) -> tuple[int, list[str], str]:
    child = CHILD.format(extras=EXTRAS if block else (), argv=list(argv))
    out = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=600, check=False
    )
    report = json.loads(out.stderr.strip().splitlines()[-1])
    return report["code"], report["modules"], out.stdout


@pytest.mark.parametrize("block", [True, False])
def test_a_greedy_run_imports_no_extra(block):
    """Without the extras' libraries, and with them installed: a greedy run imports none of
    them (but gymnasium where installed: importing agents registers its env id), nor any
    allocator module of agents (the registry names them without importing them; it reads the
    shipped checkpoints' file names through agents.shipped, which imports no torch)."""
    code, modules, stdout = _run_without_extras(
        "--scenario", "tiny", "--policy", "greedy", block=block
    )
    assert code == 0 and "completion rate" in stdout
    heavy = [e for e in EXTRAS if block or e != "gymnasium"]
    assert not [m for m in modules if m.split(".")[0] in heavy]
    assert [m for m in modules if m.startswith("agents.")] == [
        "agents.checkpoints",
        "agents.params",
        "agents.registry",
        "agents.shipped",
    ]


def test_the_registry_lists_learned_and_routing_allocators_without_their_libraries():
    code, modules, stdout = _run_without_extras("--list", "--json")
    assert code == 0
    listed = {a["name"]: a for a in json.loads(stdout)["allocators"]}
    for name in ("dtppo", "dqn", "routing", "lookahead", "greedy", "ly"):
        assert name in listed and "failed" not in listed[name]["description"]
    assert listed["routing"]["parameters"]["solution_limit"] == 60
    assert listed["lookahead"]["parameters"]["nearest"] is True
    assert listed["greedy"]["parameters"] == {}
    assert not [m for m in modules if m.split(".")[0] in EXTRAS]


def test_an_allocator_whose_library_is_missing_is_one_clear_error():
    child = CHILD.format(extras=EXTRAS, argv=["--scenario", "tiny", "--policy", "routing"])
    out = subprocess.run(
        [sys.executable, "-c", child], capture_output=True, text=True, timeout=600, check=False
    )
    first = out.stderr.splitlines()[0]
    assert first.startswith("error: policy 'routing': cannot load agents.routing")
    assert "gastwin[routing]" in first and json.loads(out.stderr.splitlines()[-1])["code"] == 2
