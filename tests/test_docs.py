"""The code's references to the architecture resolve: every "docs/ARCHITECTURE.md habit N" a
module cites is a heading of docs/ARCHITECTURE.md, and no module cites a file the repository
does not have."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
PACKAGES = ("planning", "desim", "agents", "web_viewer", "benchmarks", "tools", "tests")


def _sources() -> list[Path]:
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*") if p.suffix in (".py", ".md")]
    return sorted(files)


def test_every_habit_reference_is_a_heading_of_the_architecture():
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text()
    headings = {int(n) for n in re.findall(r"^### Habit (\d+):", text, flags=re.M)}
    assert headings == set(range(1, 18))
    cited: dict[str, set[int]] = {}
    for path in _sources():
        for match in re.finditer(r"ARCHITECTURE\.md habits? ([\d, ]+)", path.read_text()):
            numbers = {int(n) for n in re.findall(r"\d+", match.group(1))}
            cited.setdefault(str(path.relative_to(ROOT)), set()).update(numbers)
    assert cited, "no module cites the architecture"
    for where, numbers in cited.items():
        assert numbers <= headings, f"{where} cites habits {sorted(numbers - headings)}"


def test_no_reference_to_a_missing_design_file():
    missing = "DESIGN" + ".md"  # spelt apart so that this file does not cite it
    for path in _sources():
        assert missing not in path.read_text(), f"{path} cites {missing} (not in the repository)"


def test_contributing_and_changelog_exist():
    for name in ("CONTRIBUTING.md", "CHANGELOG.md", "docs/ARCHITECTURE.md", "docs/MODEL.md"):
        assert (ROOT / name).is_file(), name


def test_ci_lints_and_type_checks_before_the_tests():
    lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    steps = ["ruff check .", "ruff format --check .", "mypy"]
    where = [lines.index(step) for step in steps]
    tests = next(i for i, line in enumerate(lines) if "python -m pytest" in line)
    assert where == sorted(where) and where[-1] < tests
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert 'files = ["planning", "desim", "agents", "web_viewer"]' in pyproject
    assert '"mypy==' in pyproject


def test_the_architecture_lists_every_module():
    index = (ROOT / "docs" / "ARCHITECTURE.md").read_text().split("\n## Module index\n", 1)[1]
    missing = [
        path.relative_to(ROOT).as_posix()
        for package in ("planning", "desim", "agents", "web_viewer")
        for path in sorted((ROOT / package).rglob("*.py"))
        if path.name != "__main__.py" and f"`{path.relative_to(ROOT).as_posix()}`" not in index
    ]
    assert not missing, f"docs/ARCHITECTURE.md's module index lacks {missing}"
