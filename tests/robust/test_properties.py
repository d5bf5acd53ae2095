"""Property tests of issue 15: scenarios, maps, traces, snapshots and checkpoints mutated from
valid ones (the cases of tools/fuzz.py and the mutators of desim.testing, driven by Hypothesis so failures shrink) each give
success or the one documented error of their kind, never another exception."""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tools import fuzz

ROOT = Path(__file__).parents[2]

FAST = settings(
    max_examples=15,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
LONG = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
KINDS = ["scenario", "map", "trace", "snapshot", "checkpoint"]


@functools.cache
def _bases() -> fuzz.Bases:
    return fuzz.Bases(Path(tempfile.mkdtemp(prefix="gastwin-props-")))


def _check(kind: str, rng) -> None:
    work = _bases().work
    outcome = fuzz.CASES[kind](_bases(), rng, work / f"{kind}.in")
    assert outcome in ("ok", "refused")


@pytest.mark.parametrize("kind", KINDS)
@FAST
@given(rng=st.randoms(use_true_random=False))
def test_mutated_inputs_succeed_or_raise_their_documented_error(kind, rng):
    _check(kind, rng)


@FAST
@given(rng=st.randoms(use_true_random=False))
def test_randomised_runs_conserve_tasks_and_continue_from_a_snapshot(rng):
    assert fuzz.case_runs(_bases(), rng, _bases().work / "run.in") == "ok"


@pytest.mark.slow
@pytest.mark.parametrize("kind", [*KINDS, "runs"])
@LONG
@given(rng=st.randoms(use_true_random=False))
def test_mutated_inputs_long(kind, rng):
    _check(kind, rng)
