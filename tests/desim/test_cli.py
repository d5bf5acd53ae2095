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


# ---------------------------------------------------------------- issue 16 regressions

AUCTION_TOML = """\
name = "mine"
policy = "auction"
[station]
layout = "tiny.txt"
[horizon]
horizon_slots = 6
[tasks.kinds.a]
service_s = 30.0
inspect_wh = 1.0
"""


def test_the_scenario_policy_field_is_the_default_allocator(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text(AUCTION_TOML)
    assert main(["--scenario", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["policy"] == "auction"
    # --policy still wins over the scenario's
    assert main(["--scenario", str(path), "--policy", "greedy", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["policy"] == "greedy"


def test_hints_after_a_run_repeat_the_scenario_as_given(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    path.write_text(AUCTION_TOML)
    assert main(["--scenario", str(path), "--robots", "1", "--seed", "3"]) == 0
    out = capsys.readouterr().out
    lines = {
        line.split(":", 1)[0]: line.split(":", 1)[1] for line in out.splitlines() if ":" in line
    }
    for hint in ("compare", "record"):
        assert f"--scenario {path}" in lines[hint] and "--robots 1" in lines[hint], out
        assert "--seed 3" in lines[hint]
    assert "--policy greedy" in lines["compare"] and "--trace run.jsonl" in lines["record"]
    # and the record hint runs as printed
    command = lines["record"].strip().split()[3:]  # after "python -m desim.scenario"
    command[command.index("run.jsonl")] = str(tmp_path / "run.jsonl")
    assert main([*command, "--json"]) == 0
    assert (tmp_path / "run.jsonl").is_file()


def test_hints_keep_the_twin_and_the_field_store(tmp_path, capsys):
    """Issue 26: a hint that drops --twin or --field-store is another run."""
    store = tmp_path / "fields"
    argv = ["--scenario", "tiny", "--horizon-slots", "5", "--twin", "--field-store", str(store)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    hints = [line for line in out.splitlines() if line.startswith(("compare:", "record:"))]
    assert len(hints) == 2, out
    for hint in hints:
        assert "--twin" in hint and f"--field-store {store}" in hint, hint


def test_list_json_is_the_listing_as_data(capsys):
    assert main(["--list", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    names = [s["name"] for s in data["scenarios"]]
    assert "gas_station" in names and "tiny" in names
    gas = next(s for s in data["scenarios"] if s["name"] == "gas_station")
    assert gas["robots"] == 4 and 0 < gas["rho"] < gas["rho_at_chi_half"]
    allocators = {a["name"]: a for a in data["allocators"]}
    assert "greedy" in allocators and sum(a["default"] for a in allocators.values()) == 1


def test_empty_runs_print_na_not_a_rate_over_nothing(capsys):
    assert main(["--scenario", "tiny", "--horizon-slots", "1"]) == 0
    out = capsys.readouterr().out
    line = next(row for row in out.splitlines() if "completion rate (%)" in row)
    assert "n/a" in line and "100.00" not in line and "0.00" not in line, line


def test_set_changes_a_scenario_field_and_names_the_option(capsys):
    assert main(["--scenario", "tiny", "--set", "robots.count=1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["robots"] == 1
    for bad, words in (
        ("junk", ("--set", "'junk' is not FIELD=VALUE")),
        ("lyapunov.nope=1", ("--set", "lyapunov.nope")),
        ("robots.count=0", ("--set", "robots.count")),
    ):
        assert main(["--scenario", "tiny", "--set", bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1
        for word in words:
            assert word in err, err


@pytest.mark.parametrize(
    ("args", "option"),
    [(["--robots", "0"], "--robots"), (["--rate", "-1"], "--rate"), (["--seed", "x"], "--seed")],
)
def test_errors_name_the_option(args, option, capsys):
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["--scenario", "tiny", *args]))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {option}") or f"argument {option}" in err, err


def test_list_marks_the_default_allocator_and_fits_80_columns(capsys):
    from desim.cli import _list, default_policy
    from desim.scenario import load_scenario

    _list(width=80)
    out = capsys.readouterr().out
    assert max(len(line) for line in out.splitlines()) <= 80
    default = default_policy(load_scenario("gas_station"))
    assert any(line.strip("│ ").startswith(f"{default} *") for line in out.splitlines()), out


def test_verbose_logs_and_quiet_silences(capsys):
    assert main(["--scenario", "tiny", "--json", "-v"]) == 0
    captured = capsys.readouterr()
    assert "INFO: desim.cli: running tiny" in captured.err
    json.loads(captured.out)  # stdout stays one JSON object
    assert main(["--scenario", "tiny", "--json", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["--scenario", "tiny", "--json"]) == 0
    assert capsys.readouterr().err == ""


def test_tasks_and_robots_csv(tmp_path, capsys):
    import csv

    from desim.export import ROBOT_FIELDS, TASK_FIELDS

    tasks, robots = tmp_path / "tasks.csv", tmp_path / "robots.csv"
    argv = ["--scenario", "tiny", "--seed", "1", "--policy", "greedy", "--json"]
    assert main([*argv, "--tasks-csv", str(tasks), "--robots-csv", str(robots)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    with tasks.open(newline="") as fh:
        task_rows = list(csv.DictReader(fh))
    with robots.open(newline="") as fh:
        robot_rows = list(csv.DictReader(fh))
    assert tuple(task_rows[0]) == TASK_FIELDS and tuple(robot_rows[0]) == ROBOT_FIELDS
    assert len(task_rows) == metrics["generated"]
    done = [r for r in task_rows if r["outcome"] == "completed"]
    assert len(done) == metrics["completed"]
    for r in done:
        assert float(r["arrival_s"]) <= float(r["start_s"]) <= float(r["end_s"])
        assert float(r["waiting_s"]) == pytest.approx(float(r["start_s"]) - float(r["arrival_s"]))
        assert r["robot"] != ""
    started = [r for r in task_rows if r["start_s"] != ""]
    mean_wait = sum(float(r["waiting_s"]) for r in started) / len(started) / 60.0
    assert mean_wait == pytest.approx(metrics["mean_wait_min"], abs=1e-4)
    assert len(robot_rows) == metrics["robots"]
    assert sum(float(r["distance_m"]) for r in robot_rows) == pytest.approx(
        metrics["distance_m"], abs=1e-3
    )
    assert sum(float(r["energy_wh"]) for r in robot_rows) == pytest.approx(
        metrics["energy_wh"], abs=1e-3
    )
    utilisation = sum(float(r["utilisation"]) for r in robot_rows) / len(robot_rows)
    assert utilisation == pytest.approx(metrics["utilization"], abs=1e-5)
    assert sum(int(r["tasks_completed"]) for r in robot_rows) == metrics["completed"]


def test_csv_errors_name_the_option_and_leave_no_partial_file(tmp_path, capsys):
    missing = tmp_path / "no" / "t.csv"
    assert main(["--scenario", "tiny", "--tasks-csv", str(missing)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --tasks-csv: cannot write") and err.count("\n") == 1
    assert main(["--scenario", "tiny", "--robots-csv", str(tmp_path)]) == 2
    assert "--robots-csv" in capsys.readouterr().err
    # a run that fails leaves an existing file as it was
    old = tmp_path / "t.csv"
    old.write_text("old\n")
    assert main(["--scenario", "tiny", "--policy", "nope", "--tasks-csv", str(old)]) == 2
    assert old.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv"]
