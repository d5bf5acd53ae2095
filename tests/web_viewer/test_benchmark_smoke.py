"""The viewer benchmark runs end to end (DESIGN.md habit 16): `--quick` in a subprocess."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


@pytest.mark.slow
def test_viewer_benchmark_quick_ends_with_the_ratio():
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "viewer.py"), "--quick"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines and lines[0].startswith("machine: ")
    assert re.fullmatch(r"ratio: \d+\.\d+", lines[-1]), lines[-1]
    assert sum("scene updates/s" in line for line in lines) == 3
