"""The fuzz round of issue 15 in CI: a short fixed-seed round of tools/fuzz.py over every kind
of input (scenario, map, trace, snapshot, checkpoint, randomised runs) handles all cleanly."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[2]


def _round(n: int, seed: int, timeout: float = 60.0) -> list[str]:
    out = subprocess.run(
        [sys.executable, "tools/fuzz.py", "--n", str(n), "--seed", str(seed)]
        + ["--timeout", str(timeout)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=1800,
    )
    lines = out.stdout.strip().splitlines()
    assert out.returncode == 0, out.stdout + out.stderr
    return lines


def test_short_fixed_seed_round_is_handled_cleanly():
    lines = _round(4, seed=1)
    assert lines[-1].startswith("ratio: 1.0000 (24 / 24)"), lines
    kinds = {line.split(":")[0] for line in lines[1:-1]}
    assert kinds == {"scenario", "map", "trace", "snapshot", "checkpoint", "runs"}


@pytest.mark.slow
def test_longer_round_is_handled_cleanly():
    lines = _round(60, seed=7)
    assert lines[-1].startswith("ratio: 1.0000"), lines


def test_the_fuzz_round_repeats_exactly():
    import random

    from desim.testing import mutate_tree

    data = {"a": [1, 2.5, {"b": "x"}], "c": {"d": True}}
    a = mutate_tree(data, random.Random("1:scenario:3"))
    b = mutate_tree(data, random.Random("1:scenario:3"))
    assert repr(a) == repr(b) and data == {"a": [1, 2.5, {"b": "x"}], "c": {"d": True}}


def test_the_timeout_counts_cpu_seconds_not_a_busy_machine_s_wall_time():
    import os
    import time

    from tools import fuzz

    before = fuzz.cpu_seconds(os.getpid())
    if before is None:
        pytest.skip("no /proc: the fuzzer falls back to wall time")
    time.sleep(0.3)  # waiting costs no CPU
    slept = fuzz.cpu_seconds(os.getpid())
    assert slept is not None and slept - before < 0.1
    t = time.process_time()
    while time.process_time() - t < 0.3:  # computing does
        pass
    after = fuzz.cpu_seconds(os.getpid())
    assert after is not None and after - slept > 0.2
