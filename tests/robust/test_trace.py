"""Trace format 2 and defect 3 of issue 15: a trace names its format, allocator and scenario
and checks itself; read_trace validates every record and raises TraceError naming the line;
the viewer replays only a trace that passes and says why otherwise."""

from __future__ import annotations

import functools
import hashlib
import json
import random
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from desim.cli import main as scenario_main
from desim.errors import ScenarioError, TraceError
from desim.scenario import load_scenario, scenario_digest
from desim.testing import mutate_lines
from desim.trace import TRACE_FORMAT, RunEnd, RunStart, read_trace
from desim.trace_check import TraceCheck
from web_viewer.cli import load_timeline
from web_viewer.cli import main as viewer_main


@functools.cache
def _trace_lines(tmp: str = "") -> tuple[str, ...]:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run.jsonl"
        code = scenario_main(
            [
                "--scenario",
                "tiny",
                "--seed",
                "3",
                "--policy",
                "greedy",
                "--trace",
                str(path),
                "--json",
            ]
        )
        assert code == 0
        return tuple(path.read_text().splitlines())


def _write(tmp_path: Path, lines, name: str = "t.jsonl") -> Path:
    path = tmp_path / name
    path.write_text("".join(line + "\n" for line in lines))
    return path


def _v1(lines) -> list[str]:
    """The same trace as format 1 wrote it (no version, allocator or digests)."""
    out = []
    for line in lines:
        obj = json.loads(line)
        for key in ("trace_format", "allocator", "scenario_digest", "trace_digest"):
            obj.pop(key, None)
        out.append(json.dumps(obj, sort_keys=True, separators=(",", ":")))
    return out


def test_run_start_and_run_end_of_format_2(tmp_path):
    lines = _trace_lines()
    events = list(read_trace(_write(tmp_path, lines)))
    start, end = events[0], events[-1]
    assert isinstance(start, RunStart) and isinstance(end, RunEnd)
    assert start.trace_format == TRACE_FORMAT == 2
    assert start.allocator == "greedy"
    assert start.scenario_digest == scenario_digest(load_scenario("tiny"))
    body = "".join(line + "\n" for line in lines[:-1]).encode()
    assert end.trace_digest == hashlib.sha256(body).hexdigest()


def test_scenario_digest_ignores_where_the_file_was_read_from():
    a = load_scenario("tiny")
    assert scenario_digest(a) == scenario_digest(a.model_copy(update={"base_dir": "/elsewhere"}))
    from desim.scenario import with_overrides

    assert scenario_digest(a) != scenario_digest(with_overrides(a, **{"robots.count": 3}))


def test_a_format_1_trace_still_reads_with_a_note(tmp_path):
    check = TraceCheck("old")
    events = list(read_trace(_write(tmp_path, _v1(_trace_lines())), check))
    assert check.version == 1 and events[0].trace_format == 1
    assert any("format 1" in n for n in check.notes)
    notes: list[str] = []
    load_timeline(str(_write(tmp_path, _v1(_trace_lines()))), None, notes)
    assert any("format 1" in n for n in notes)


def _line_of(lines, kind: str) -> int:
    return next(i for i, line in enumerate(lines) if f'"event":"{kind}"' in line)


def _edit(lines, kind: str, **changes) -> list[str]:
    out = list(lines)
    i = _line_of(out, kind)
    obj = json.loads(out[i])
    obj.update(changes)
    out[i] = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return out


def _expect(tmp_path, lines, match: str) -> None:
    with pytest.raises(TraceError, match=match) as err:
        list(read_trace(_write(tmp_path, lines)))
    assert "\n" not in str(err.value)


def test_dropping_a_task_arrived_line_names_the_line(tmp_path):
    for version in (_trace_lines(), _v1(_trace_lines())):
        lines = list(version)
        i = _line_of(lines, "task_arrived")
        del lines[i]
        _expect(tmp_path, lines, r"t\.jsonl:\d+: .*never arrived|does not match")


def test_dropping_a_decided_line_breaks_the_digest(tmp_path):
    lines = list(_trace_lines())
    del lines[_line_of(lines, "decided")]
    _expect(tmp_path, lines, f"t.jsonl:{len(lines)}: run_end.trace_digest does not match")


BAD = [
    ("assigned", {"robot": 7}, "no robot 7"),
    ("task_arrived", {"priority": 9}, "priority: 9 outside"),
    ("task_arrived", {"priority": True}, "expected an integer"),
    ("assigned", {"t": 1e12}, "outside|after the horizon"),
    ("run_start", {"robots": 10_000_000}, "robots"),
    ("run_start", {"battery_wh": 0}, "battery_wh"),
    ("run_start", {"trace_format": 99}, "trace_format"),
    ("leg_start", {"waypoints": "nowhere"}, "waypoints"),
    ("leg_start", {"speed_mps": 0}, "speed_mps"),
    ("leg_end", {"x": "1"}, "expected a number"),
    ("assigned", {"colour": "red"}, "unknown field"),
    ("decided", {"t": 0.0}, "before the previous"),
]


@pytest.mark.parametrize(("kind", "changes", "match"), BAD, ids=[f"{b[0]}-{b[2]}" for b in BAD])
def test_bad_records_are_one_trace_error(tmp_path, kind, changes, match):
    if "trace_format" not in changes:  # format 1 has no such field
        _expect(tmp_path, _v1(_edit(_trace_lines(), kind, **changes)), match)
    _expect(tmp_path, _edit(_trace_lines(), kind, **changes), match)


def test_nan_junk_and_emptiness(tmp_path):
    lines = list(_trace_lines())
    lines[3] = lines[3].replace('"t":', '"t":NaN,"x":', 1)
    _expect(tmp_path, lines, "t.jsonl:4: not a JSON record")
    _expect(tmp_path, ["[1, 2]"], "not a JSON object")
    _expect(tmp_path, [_trace_lines()[1]], "expected run_start")
    _expect(tmp_path, [*_trace_lines(), _trace_lines()[1]], "after run_end")
    with pytest.raises(TraceError, match="no records"):
        list(read_trace(_write(tmp_path, [])))


def test_the_viewer_refuses_a_bad_trace_in_one_line(tmp_path, capsys):
    lines = list(_trace_lines())
    del lines[_line_of(lines, "task_arrived")]
    path = _write(tmp_path, lines)
    assert viewer_main(["--trace", str(path), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --trace: ") and err.count("\n") == 1 and "t.jsonl:" in err


def test_a_binary_file_is_refused(tmp_path, capsys):
    path = tmp_path / "b.jsonl"
    path.write_bytes(b"\xff\xfe\x00junk")
    assert viewer_main(["--trace", str(path), "--port", "0"]) == 2
    assert capsys.readouterr().err.startswith("error: --trace: ")


# ---------------------------------------------------------------------- properties
def mutate_trace(lines: list[str], rng: random.Random) -> list[str]:
    """Drop, duplicate, swap, cut or edit a few lines of a trace (desim.testing's mutation)."""
    return mutate_lines(lines, rng)


def check_trace_outcome(path: Path) -> str:
    """'accepted' (it reads, and the viewer's timeline answers frames) or 'refused'."""
    try:
        timeline = load_timeline(str(path), None)
    except ScenarioError:
        return "refused"
    for k in range(5):
        timeline.frame_at(timeline.t_start + (timeline.t_end - timeline.t_start) * k / 4)
    timeline.history(samples=10)
    return "accepted"


def _check_mutated(tmp_path, seed: int, old: bool) -> None:
    """A mutation of the format-2 trace (or its format-1 form) replays or is refused."""
    base = _v1(_trace_lines()) if old else list(_trace_lines())
    path = _write(tmp_path, mutate_trace(base, random.Random(seed)), f"m{seed}.jsonl")
    check_trace_outcome(path)


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.integers(0, 2**32), st.booleans())
def test_mutated_traces_replay_or_are_refused(tmp_path, seed, old):
    _check_mutated(tmp_path, seed, old)


@pytest.mark.slow
@settings(
    max_examples=1000,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(st.integers(0, 2**32), st.booleans())
def test_mutated_traces_long(tmp_path, seed, old):
    _check_mutated(tmp_path, seed, old)
