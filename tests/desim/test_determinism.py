"""Determinism in layers (docs/ARCHITECTURE.md habit 7): golden traces, digests, pinned metrics."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from desim.trace import canonical_line, digest_of, read_trace
from tests.desim.helpers import run, tiny

GOLDEN = Path(__file__).parent / "golden"
REGEN = os.environ.get("GASTWIN_REGEN_GOLDEN") == "1"


def _lines(seed: int) -> str:
    sim = run(tiny(), seed)
    return "".join(canonical_line(e) + "\n" for e in sim.recorder.events)


@pytest.mark.parametrize("seed", [1, 2])
def test_golden_trace_of_tiny(seed):
    """Byte-for-byte; regenerate on purpose only: GASTWIN_REGEN_GOLDEN=1 python -m pytest ..."""
    path = GOLDEN / f"tiny_seed{seed}.jsonl"
    text = _lines(seed)
    if REGEN:
        path.write_text(text)
    assert text == path.read_text(), f"trace of tiny seed {seed} changed; see {path}"


def test_same_seed_same_digest_other_seed_other_digest():
    a, b, c = (run(tiny(), s).recorder.digest() for s in (5, 5, 6))
    assert a == b
    assert a != c


def test_digest_is_the_same_in_another_process():
    code = "from tests.desim.helpers import run, tiny; print(run(tiny(), 11).recorder.digest())"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        cwd=Path(__file__).parents[2],
        env={**os.environ, "PYTHONHASHSEED": "123"},
    )
    assert out.stdout.strip() == run(tiny(), 11).recorder.digest()


def test_streamed_trace_file_reads_back_to_the_same_digest(tmp_path):
    from desim.policy import make_policy
    from desim.sim import Simulation
    from desim.trace import Recorder

    sc = tiny()
    rec = Recorder(keep=True, path=tmp_path / "t.jsonl")
    sim = Simulation(sc, seed=4, recorder=rec)
    pol = make_policy("greedy", sc)
    pol.reset(4)
    sim.run(pol)
    rec.close()
    back = list(read_trace(tmp_path / "t.jsonl"))
    assert digest_of(back) == rec.digest() == digest_of(rec.events)


# pinned metrics of a scripted policy: a change here is a change of the model
PINNED = {
    (1, "greedy"): {"generated": 11, "completed": 11, "energy_wh": 20.845597},
    (2, "greedy"): {"generated": 7, "completed": 6, "energy_wh": 14.279086},
    (1, "random"): None,
}
PINNED_RANDOM = {"generated": 11, "completed": 10, "energy_wh": 19.02933}


@pytest.mark.parametrize(("seed", "policy"), sorted(PINNED))
def test_pinned_metrics(seed, policy):
    m = run(tiny(), seed, policy=policy).metrics().as_row()
    want = PINNED[(seed, policy)] or PINNED_RANDOM
    got = {k: round(m[k], 6) if isinstance(m[k], float) else m[k] for k in want}
    assert got == want, json.dumps(m, sort_keys=True)
