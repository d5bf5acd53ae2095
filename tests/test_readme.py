"""What the README shows, a test executes (docs/ARCHITECTURE.md habit 14)."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import pytest

from desim.metrics import compute_metrics
from desim.trace import read_trace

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


def test_python_example_prints_what_the_readme_says(capsys):
    code = re.search(r"```python\n(.*?)```", README, re.S).group(1)
    code = "\n".join(line[2:] if line.startswith("  ") else line for line in code.splitlines())
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.strip()
    said = re.search(r"```\n\n  It prints `([^`]+)`", README)
    assert said, "README must say what its example prints"
    assert printed == said.group(1)
    # and that is the golden trace's: its completion rate and the start of its digest
    golden = ROOT / "tests" / "desim" / "golden" / "tiny_seed1.jsonl"
    completion = compute_metrics(read_trace(golden)).completion_pct
    assert (
        printed == f"{round(completion, 1)} {hashlib.sha256(golden.read_bytes()).hexdigest()[:12]}"
    )


@pytest.mark.slow
def test_the_stable_baselines3_example_runs_and_prints_what_the_readme_says(capsys):
    """Issue 26: the MaskablePPO example on gastwin/Station-v0, run as the README shows it."""
    code = next(b for b in re.findall(r"```python\n(.*?)```", README, re.S) if "MaskablePPO" in b)
    import torch

    torch.set_num_threads(1)
    exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.strip().splitlines()[-1]
    said = re.search(r"MaskablePPO.*?It prints `([^`]+)`", README, re.S)
    assert said and printed == said.group(1)
