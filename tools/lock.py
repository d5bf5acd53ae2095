"""Write ``constraints.txt``: the exact versions of gastwin's whole dependency closure (every
extra, transitive dependencies too) as installed in this environment.

    python tools/lock.py            # rewrite constraints.txt
    python tools/lock.py --check    # exit 1 if constraints.txt is not what it would write

``.ci/run`` installs with it (``PIP_CONSTRAINT``), so CI is reproducible while
``pyproject.toml`` keeps version ranges. Run it after installing a changed dependency
(``pip install -e '.[dev]'``) and commit the file with the change.
"""

from __future__ import annotations

import argparse
import re
import sys
import tomllib
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "constraints.txt"
HEADER = "# exact versions CI installs with (.ci/run); made by python tools/lock.py\n"


def _key(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def project_requirements(extras: tuple[str, ...] = ("dev",)) -> list[Requirement]:
    """The requirements of this checkout's ``pyproject.toml`` with ``extras`` (its own
    ``gastwin[...]`` references expanded), not those of whatever copy is installed."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    optional = project.get("optional-dependencies", {})
    out: list[Requirement] = []
    todo, done = list(extras), set()
    reqs = [Requirement(t) for t in project["dependencies"]]
    while todo:
        extra = todo.pop()
        if extra in done:
            continue
        done.add(extra)
        for text in optional[extra]:
            req = Requirement(text)
            if _key(req.name) == _key(project["name"]):
                todo.extend(req.extras)
            else:
                reqs.append(req)
    out.extend(reqs)
    return out


def closure(extras: tuple[str, ...] = ("dev",)) -> dict[str, str]:
    """Installed version of every distribution this project with ``extras`` needs, by
    normalised name."""
    found: dict[str, str] = {}
    todo: list[tuple[str, frozenset[str]]] = [
        (r.name, frozenset(r.extras)) for r in project_requirements(extras)
    ]
    seen: set[tuple[str, frozenset[str]]] = set()
    while todo:
        name, wanted = todo.pop()
        if (_key(name), wanted) in seen:
            continue
        seen.add((_key(name), wanted))
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue  # an optional dependency of a dependency that is not installed
        found[_key(name)] = dist.version.split("+")[0]
        for text in dist.requires or []:
            req = Requirement(text)
            envs = [{"extra": e} for e in wanted] or [{"extra": ""}]
            if req.marker is not None and not any(req.marker.evaluate(env) for env in envs):
                continue
            todo.append((req.name, frozenset(req.extras)))
    return found


def render(pins: dict[str, str]) -> str:
    return HEADER + "".join(f"{name}=={version}\n" for name, version in sorted(pins.items()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="compare instead of writing")
    args = p.parse_args(argv)
    text = render(closure())
    if args.check:
        same = OUT.is_file() and OUT.read_text() == text
        print("constraints.txt is up to date" if same else "constraints.txt differs")
        return 0 if same else 1
    OUT.write_text(text)
    print(f"wrote {OUT.name} ({text.count(chr(10)) - 1} pins)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
