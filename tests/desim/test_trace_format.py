"""The fast trace writer gives the bytes of its definition (json.dumps of the rounded record)."""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from desim import trace, trace_lines
from desim.trace import EVENT_TYPES, canonical_line, read_trace

GOLDEN = Path(__file__).parent / "golden"

floats = st.floats(allow_nan=False, allow_infinity=False) | st.sampled_from(
    [0.0, -0.0, 1e-7, 0.0005, 0.0015, 2.675, 1e16, 123456.0004999, -3.5e-4]
)
texts = st.text(max_size=8) | st.sampled_from(["", 'q"uote', "back\\slash", "é", "\n"])


def _values(annotation: str) -> st.SearchStrategy:
    """Values of a field by its annotation (the records' annotations are strings)."""
    if annotation.startswith("tuple"):
        pair = st.tuples(floats, floats)
        return st.lists(pair, max_size=5).map(tuple)
    options = {"float": floats, "int": st.integers(-(10**6), 10**9), "bool": st.booleans()}
    options["str"] = texts
    parts = [p.strip() for p in annotation.split("|")]
    strategies = [st.none() if p == "None" else options[p] for p in parts]
    return st.one_of(*strategies)


@st.composite
def records(draw):
    cls = draw(st.sampled_from(sorted(EVENT_TYPES.values(), key=lambda c: c.kind)))
    values = {}
    for f in dataclasses.fields(cls):
        ann = f.type if isinstance(f.type, str) else typing.get_type_hints(cls)[f.name]
        values[f.name] = draw(_values(str(ann)))
    return cls(**values)


@settings(max_examples=400, deadline=None)
@given(records())
def test_fast_writer_equals_json_dumps_of_the_rounded_record(ev):
    assert canonical_line(ev) == trace_lines._reference_line(ev)


def test_ints_in_float_fields_and_subclasses_are_written_as_json_writes_them():
    import numpy as np

    ev = trace.LegEnd(3, 1, None, np.float64(0.1234567), 2, 0.5, True, False)
    assert canonical_line(ev) == trace_lines._reference_line(ev)
    ev = trace.Sync(1.0, 2, True, float("1e300"), -0.0)
    assert canonical_line(ev) == trace_lines._reference_line(ev)


@pytest.mark.parametrize("bad", [float("inf"), float("-inf"), float("nan")])
def test_non_finite_floats_are_refused_like_json_does(bad):
    for ev in (
        trace.Assigned(1.0, 0, 1, bad),
        trace.LegStart(1.0, 0, None, "dock", 1.0, 1.0, 2.0, ((0.5, 0.5), (bad, 1.5))),
    ):
        with pytest.raises(ValueError):
            trace_lines._reference_line(ev)
        with pytest.raises(ValueError):
            canonical_line(ev)


@pytest.mark.parametrize("seed", [1, 2])
def test_golden_records_are_written_back_to_their_lines(seed):
    path = GOLDEN / f"tiny_seed{seed}.jsonl"
    lines = path.read_text().splitlines()
    assert [canonical_line(ev) for ev in read_trace(path)] == lines


@settings(max_examples=3000, deadline=None)
@given(
    st.floats(allow_nan=False, allow_infinity=False, min_value=-2e12, max_value=2e12)
    | st.floats(allow_nan=False, allow_infinity=False, min_value=-1e-3, max_value=1e-3)
    | st.integers(-(10**12), 10**12).map(lambda n: n / 1000.0)
    | st.integers(-(10**9), 10**9).map(lambda n: n / 1e6 + 5e-7),
    st.sampled_from([3, 6]),
)
def test_float_texts_are_repr_of_round(value, digits):
    """The fixed-point shortcut of the writers is repr(round(x, d)) over and around its range
    (ties such as n/1000 and n/1e6 + 5e-7 included), memo or no memo."""
    trace_lines._MEMOS[digits].clear()
    want = repr(round(value, digits))
    assert trace_lines._float_text(value, digits) == want
    assert trace_lines._float_text(value, digits) == want  # now from the memo, where remembered
    assert (trace_lines._MEMOS[digits].get(value) or trace_lines._float_text(value, digits)) == want


def test_remembered_texts_keep_the_sign_of_zero():
    """0.0 == -0.0 as dict keys: the memos must not give one's text for the other."""
    for first, second in [(0.0, -0.0), (-0.0, 0.0)]:
        for ev in (
            trace.LegStart(1.0, 0, None, "dock", 1.0, 1.0, 2.0, ((first, 1.5), (2.5, first))),
            trace.LegStart(1.0, 0, None, "dock", 1.0, 1.0, 2.0, ((second, 1.5), (2.5, second))),
            trace.Assigned(first, 0, 1, second),
            trace.Assigned(second, 0, 1, first),
        ):
            assert canonical_line(ev) == trace_lines._reference_line(ev)


@pytest.mark.slow
def test_float_texts_over_millions_of_values():
    """The fixed-point shortcut against repr(round(x, d)) over 4.2 M seeded values (each of
    2.1 M at 3 and at 6 decimals): uniform over the whole range and near zero, ties of
    milliseconds and micro-units, exponential and log-uniform magnitudes."""
    import numpy as np

    rng = np.random.default_rng(0)
    samples = [
        rng.uniform(-1e12, 1e12, 300_000),
        rng.uniform(-1e4, 1e4, 300_000),
        rng.uniform(-1, 1, 300_000),
        np.round(rng.uniform(0, 1e6, 300_000), 3) + 0.0005,
        np.round(rng.uniform(0, 1e3, 300_000), 6) + 5e-7,
        rng.exponential(1e-3, 300_000),
        10.0 ** rng.uniform(-5, 12.5, 300_000),
    ]
    bad = []
    for arr in samples:
        for x in arr.tolist():
            for d in (3, 6):
                if trace_lines._float_text(x, d) != repr(round(x, d)):
                    bad.append((x, d))
    assert bad == []
