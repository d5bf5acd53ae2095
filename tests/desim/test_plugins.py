"""Allocator plugins (issue 16): an entry point of group ``gastwin.policies`` may name a Policy
class, a factory ``f(scenario) -> Policy`` or a module that registers on import; all three
work from the command line and show in ``--list``, and a broken one is listed without
breaking the others. The plugin is a real distribution: ``tests/data/plugin`` holds the
package and the ``.dist-info`` that installing it writes (its ``entry_points.txt``), found
on ``sys.path`` as any installed package is; the slow test pip-installs it into a venv."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]
PLUGIN = ROOT / "tests" / "data" / "plugin"
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _run(*args: str, python: str = sys.executable, plugin_on_path: bool = True):
    env = dict(os.environ)
    paths = [str(PLUGIN)] if plugin_on_path else []
    paths += [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *paths])
    return subprocess.run(
        [python, "-m", "desim.scenario", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=300,
    )


def test_class_factory_and_module_plugins_are_listed():
    done = _run("--list")
    assert done.returncode == 0, done.stderr
    rows = {line.strip("│ ").split(" ", 1)[0]: line for line in done.stdout.splitlines()}
    assert "first valid task in candidate order" in rows["classalloc"]
    assert "FirstValid, built by a factory" in rows["factoryalloc"]
    assert "registered by a module on import" in rows["modulealloc"]
    assert "failed to load" in rows["brokenalloc"] and "failed to load" in rows["notapolicy"]
    assert "greedy" in rows and "routing" in rows.get("routing *", rows.get("routing", ""))


@pytest.mark.parametrize("name", ["classalloc", "factoryalloc", "modulealloc"])
def test_each_plugin_form_runs_and_matches_the_rule(name):
    args = ["--scenario", "tiny", "--seed", "1", "--json"]
    done = _run(*args, "--policy", name)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""  # a broken plugin beside it is no noise in an unrelated run
    got = json.loads(done.stdout)
    assert got["policy"] == name and got["completed"] > 0
    if name != "classalloc":  # every form builds the same allocator: the same run
        ref = json.loads(_run(*args, "--policy", "classalloc").stdout)
        assert {k: v for k, v in got.items() if k not in ("policy", "digest")} == {
            k: v for k, v in ref.items() if k not in ("policy", "digest")
        }


def test_a_broken_plugin_is_one_error_line_when_asked_for():
    for name, words in (("brokenalloc", "not installed"), ("notapolicy", "not a class")):
        done = _run("--scenario", "tiny", "--policy", name)
        assert done.returncode == 2
        assert done.stderr.count("\n") == 1 and done.stderr.startswith("error: "), done.stderr
        assert name in done.stderr and words in done.stderr


def test_without_the_plugin_the_names_are_unknown():
    done = _run("--scenario", "tiny", "--policy", "factoryalloc", plugin_on_path=False)
    assert done.returncode == 2 and "policy 'factoryalloc': unknown" in done.stderr


def test_the_readme_example_is_the_tested_plugin():
    """The README's example allocator is the test package's, and it builds and acts."""
    block = re.search(r"## Plugins\n.*?```python\n(.*?)```", README, re.S)
    assert block, "README needs a '## Plugins' section with a python example"
    code = block.group(1)
    assert code == (PLUGIN / "gastwin_example" / "alloc.py").read_text(encoding="utf-8")
    assert len([line for line in code.splitlines() if line.strip()]) <= 16
    toml = re.search(r"## Plugins\n.*?```toml\n(.*?)```", README, re.S)
    assert toml, "README's plugin section shows the pyproject.toml entry points"
    shown = dict(re.findall(r'^(\w+) = "([\w.:]+)"', toml.group(1), re.M))
    listed = (PLUGIN / "gastwin_example-0.1.0.dist-info" / "entry_points.txt").read_text()
    installed = dict(re.findall(r"^(\w+) = ([\w.:]+)$", listed, re.M))
    for name, target in shown.items():
        assert installed.get(name) == target, (name, target)

    from desim.policy import Policy
    from desim.scenario import load_scenario
    from desim.sim import Simulation

    namespace: dict = {}
    exec(compile(code, "README.md", "exec"), namespace)
    scenario = load_scenario("tiny")
    policy = namespace["make_policy"](scenario)
    assert isinstance(policy, Policy)
    sim = Simulation(scenario, seed=1)
    policy.reset(1)
    while (decision := sim.run_until_decision()) is not None:
        action = policy.act(decision)
        assert decision.mask[action]
        sim.answer(decision, action)
    assert sim.metrics().completed > 0


@pytest.mark.slow
def test_pip_installed_plugin_works(tmp_path):
    """The plugin pip-installed (no network: no deps, no build isolation) into a venv that
    sees this environment's packages."""
    source = tmp_path / "src"  # a copy: a build writes build/ and egg-info beside the sources
    shutil.copytree(PLUGIN / "gastwin_example", source / "gastwin_example")
    shutil.copy(PLUGIN / "pyproject.toml", source)
    env_dir = tmp_path / "venv"
    # no pip of its own: this environment's pip and setuptools (>= 70.1 builds wheels itself)
    venv.create(env_dir, system_site_packages=True, with_pip=False)
    python = str(env_dir / ("Scripts" if os.name == "nt" else "bin") / "python")
    pip = [python, "-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index"]
    done = subprocess.run(
        [*pip, str(source)], capture_output=True, text=True, timeout=600, cwd=tmp_path
    )
    assert done.returncode == 0, done.stdout + done.stderr
    args = ["--scenario", "tiny", "--seed", "1", "--json", "--policy", "factoryalloc"]
    run = _run(*args, python=python, plugin_on_path=False)
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["policy"] == "factoryalloc"
