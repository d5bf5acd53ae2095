"""pyproject.toml keeps version ranges (torch the one exact pin), extras by use, and
constraints.txt pins every one of them to a version inside its range (what .ci/run installs)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _key(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirements() -> list[Requirement]:
    texts = list(PROJECT["dependencies"])
    for items in PROJECT["optional-dependencies"].values():
        texts += items
    return [r for r in map(Requirement, texts) if _key(r.name) != "gastwin"]


def _pins() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, _, version = line.partition("==")
            pins[_key(name)] = version
    return pins


def test_the_runtime_dependencies_are_ranges_but_torch():
    exact = [
        r.name
        for r in map(Requirement, PROJECT["dependencies"] + PROJECT["optional-dependencies"]["all"])
        if any(s.operator == "==" for s in r.specifier)
    ]
    assert exact == []
    learning = [Requirement(t) for t in PROJECT["optional-dependencies"]["learning"]]
    assert [str(r) for r in learning if r.name == "torch"] == ["torch==2.13.0"]
    core = {_key(Requirement(t).name) for t in PROJECT["dependencies"]}
    assert not core & {"torch", "ortools", "viser", "gymnasium", "paho-mqtt", "amqtt"}


def test_the_extras_cover_the_uses():
    assert {"learning", "routing", "viewer", "fleet", "dev"} <= set(
        PROJECT["optional-dependencies"]
    )


def test_constraints_pin_every_requirement_within_its_range():
    pins = _pins()
    for req in _requirements():
        assert _key(req.name) in pins, f"constraints.txt has no pin for {req.name}"
        assert req.specifier.contains(pins[_key(req.name)], prereleases=True), (
            f"constraints.txt pins {req.name}=={pins[_key(req.name)]}, outside {req.specifier}"
        )


def test_ci_installs_with_the_constraints():
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'export PIP_CONSTRAINT="$PWD/constraints.txt"' in ci
    assert ci.index("export PIP_CONSTRAINT") < ci.index("\npip install")
