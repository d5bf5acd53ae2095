"""The tools' command lines (issue 26): they write under runs/ unless asked for another file,
and their --help names every default, like the main commands'."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.parametrize(
    ("tool", "defaults"),
    [
        ("calibrate_heavy.py", ["runs/calibrate_heavy/heavy_regime.md", "100-109", "(default: 2)"]),
        ("lookahead_probe.py", ["runs/lookahead_probe/lookahead_probe.md", "100-101"]),
    ],
)
def test_tools_write_under_runs_by_default_and_say_so_in_their_help(tool, defaults):
    done = subprocess.run(
        [sys.executable, str(ROOT / "tools" / tool), "--help"],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    text = " ".join(done.stdout.split())
    for default in defaults:
        assert f"default: {default}" in text or default in text, (default, text)
    assert "--quiet" in text
    assert "docs/heavy_regime.md)" not in text.split("--out")[1][:80]
