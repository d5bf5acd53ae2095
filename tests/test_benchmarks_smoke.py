"""Every benchmark runs end to end (docs/ARCHITECTURE.md habit 16): ``--quick`` in a subprocess, ending
with its ``ratio:`` line, plus what each one must also print."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]

# script -> lines or fragments its quick run must print beside the final ratio
BENCHMARKS = {
    "plant.py": [
        "bare SimPy events/s",
        "ratio by CPU time without trace output",
        "trace output alone, all three",
    ],
    "twin.py": ["fork + 600 s look-ahead"],
    "viewer.py": ["scene updates/s"] * 3,
    "allocators.py": ["## Sanity"],
    "training.py": ["MaskablePPO steps per CPU second", "ours independent with 2 workers"],
    "planning.py": ["distance field"],
    "experiments.py": ["speed-up of 2 workers over 1", "same results.csv bytes: yes"],
    "scale.py": ["decision latency"] * 9 + ["of 2: yard512 (warm store)"] * 2,
    "fleet.py": ["master msg/s"],
    "generalist.py": ["CPU time of the thread"] * 2,
    "chaos.py": ["tasks double-held", "tasks lost", "master crashes"],
    "order_updates.py": ["paired difference (updates - new orders)", "waiting for the order"],
}
# how each script makes its short run
QUICK = {"planning.py": ["--rows", "10", "--ompl-rows", "3"]}


@pytest.mark.slow
@pytest.mark.parametrize("script", sorted(BENCHMARKS))
def test_benchmark_quick_ends_with_the_ratio(script):
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / script), *QUICK.get(script, ["--quick"])],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    assert lines, "the benchmark printed nothing"
    assert re.fullmatch(r"ratio: \d+\.\d+", lines[-1]), lines[-1]
    for fragment in set(BENCHMARKS[script]):
        want = BENCHMARKS[script].count(fragment)
        assert sum(fragment in line for line in lines) >= want, (fragment, done.stdout[-2000:])


@pytest.mark.slow
def test_plant_instruction_counts_end_with_their_ratio():
    """``plant.py --instructions`` (callgrind): the plant's and bare SimPy's instructions per
    event, and their ratio; skipped where valgrind is missing or cannot toggle on the Python
    function it counts inside."""
    import shutil

    if shutil.which("valgrind") is None:
        pytest.skip("valgrind is not installed")
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "plant.py"), "--instructions"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if done.returncode == 3 and "counted nothing" in done.stderr:
        pytest.skip(done.stderr.strip().splitlines()[-1][:200])
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.strip().splitlines()
    plant = re.search(r"plant: (\d+) SimPy events .*, (\d+) Ir/event", done.stdout)
    bare = re.search(r"bare SimPy: (\d+) events, (\d+) Ir/event", done.stdout)
    assert plant and bare, done.stdout
    assert int(plant.group(2)) > int(bare.group(2)) > 0  # a plant event does more than a timeout
    ratio = re.fullmatch(r"instructions ratio: (\d+\.\d+)", lines[-1])
    assert ratio, lines[-1]
    assert float(ratio.group(1)) == pytest.approx(
        int(bare.group(2)) / int(plant.group(2)), abs=1e-3
    )
