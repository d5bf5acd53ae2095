"""What the README shows, a test executes (docs/ARCHITECTURE.md habit 14)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).parents[1]
README = (ROOT / "README.md").read_text()


def test_quick_start_has_two_commands_and_ci_runs_the_test_one():
    block = re.search(r"## Quick start\n\n```\n(.*?)```", README, re.S)
    assert block, "README needs a '## Quick start' section with a fenced block"
    commands = [line for line in block.group(1).splitlines() if line.strip()]
    assert len(commands) == 2
    assert "python -m desim.scenario" in commands[0]
    assert "pytest" in commands[1]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert commands[1] in ci, ".ci/run must run exactly the README's test command"


def test_python_example_runs():
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    code = "\n".join(line[2:] if line.startswith("  ") else line for line in code.splitlines())
    exec(compile(code, "README.md", "exec"), {})
