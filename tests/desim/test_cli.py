"""The command line: output, JSON, --list, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from desim.cli import main

ROOT = Path(__file__).parents[2]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "desim.scenario", *args], capture_output=True, text=True, cwd=ROOT
    )


def test_default_run_prints_the_metrics_table():
    out = _cli("--horizon-slots", "30")
    assert out.returncode == 0, out.stderr
    assert "gas_station" in out.stdout and "completion rate (%)" in out.stdout
    assert "compare:" in out.stdout


def test_json_is_one_object_with_the_metrics(capsys):
    assert main(["--scenario", "tiny", "--seed", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    from desim.cli import default_policy
    from desim.scenario import load_scenario

    assert data["scenario"] == "tiny" and data["seed"] == 1
    assert data["policy"] == default_policy(load_scenario("tiny"))
    assert 0 <= data["completion_pct"] <= 100 and len(data["digest"]) == 64


def test_overrides_reach_the_run(capsys):
    assert (
        main(
            [
                "--scenario",
                "tiny",
                "--robots",
                "3",
                "--rate",
                "1.5",
                "--horizon-slots",
                "7",
                "--policy",
                "random",
                "--json",
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["robots"] == 3 and data["horizon_min"] == pytest.approx(7.0)
    assert data["policy"] == "random"


def test_list_shows_scenarios_with_load_and_policies(capsys):
    assert main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in ("gas_station", "gas_station_complex", "pathfinding", "tiny", "greedy", "random"):
        assert name in out


def test_trace_file_is_written(tmp_path, capsys):
    path = tmp_path / "run.jsonl"
    assert main(["--scenario", "tiny", "--trace", str(path), "--json"]) == 0
    digest = json.loads(capsys.readouterr().out)["digest"]
    from desim.trace import digest_of, read_trace

    assert digest_of(read_trace(path)) == digest


BAD_FILE = """\
name = "bad"
[station]
layout = "tiny.txt"
[tasks]
wheels = 3
[tasks.kinds.a]
service_s = 1.0
inspect_wh = 1.0
"""

UNREACHABLE = """\
##########
#D...#..p#
#....#..V#
##########
"""


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--policy", "nope"], "policy 'nope': unknown"),
        (["--scenario", "nope"], "scenario 'nope': no such built-in scenario"),
        (["--scenario", "missing.toml"], "missing.toml: scenario file not found"),
        (["--robots", "0"], "field 'robots.count'"),
        (["--rate", "-1"], "field 'tasks.routine_rate_per_min'"),
        (["--horizon-slots", "0"], "field 'horizon.horizon_slots'"),
        (["--seed", "-3"], "--seed: -3 is negative"),
        (["--seed", "x"], "argument --seed: invalid int value"),
        (["--trace", "/nonexistent-dir/x.jsonl"], "--trace: cannot write"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, expected, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(
            main([*args, "--horizon-slots", "5"] if "--horizon-slots" not in args else args)
        )
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and expected in err and err.count("\n") == 1, err


def test_unknown_field_in_a_scenario_file(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(BAD_FILE)
    assert main(["--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: field 'tasks.wheels': unknown field" in err


def test_unreachable_point_and_unreadable_map(tmp_path, capsys):
    (tmp_path / "yard.txt").write_text(UNREACHABLE)
    toml = BAD_FILE.replace("tiny.txt", "yard.txt").replace("wheels = 3\n", "")
    (tmp_path / "s.toml").write_text(toml)
    assert main(["--scenario", str(tmp_path / "s.toml")]) == 2
    assert "inspection point 0 at row 1 col 8 is unreachable" in capsys.readouterr().err
    (tmp_path / "m.toml").write_text(toml.replace('layout = "yard.txt"', 'map = "broken.map"'))
    (tmp_path / "broken.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n")
    assert main(["--scenario", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert "broken.map" in err and err.count("\n") == 1


def test_subprocess_error_has_no_traceback():
    out = _cli("--policy", "nope")
    assert out.returncode == 2
    assert out.stderr.strip().startswith("error: policy 'nope'") and "Traceback" not in out.stderr
