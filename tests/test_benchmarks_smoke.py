"""The plant benchmark runs end to end (DESIGN.md habit 16): `--quick` in a subprocess."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.slow
def test_plant_benchmark_quick_ends_with_the_ratio():
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "plant.py"), "--quick"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert lines, "the benchmark printed nothing"
    assert re.fullmatch(r"ratio: \d+\.\d+", lines[-1]), lines[-1]
