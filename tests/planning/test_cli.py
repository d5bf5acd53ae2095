"""``python -m planning`` as a user runs it: exit codes 0/1/2 and what it prints."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path as FsPath

import pytest

ROOT = FsPath(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "movingai"


def run(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "planning", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )


def _assert_one_line_error(proc, *fragments):
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    assert "Traceback" not in proc.stderr
    for f in fragments:
        assert f in lines[0]


@pytest.mark.parametrize("method", ["field", "astar"])
def test_check_ok(method):
    proc = run(
        "check", DATA / "maze-32-32-2.map", DATA / "maze-32-32-2-even-1.scen", "--method", method
    )
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "rows: 230" in out and "mismatches: 0" in out
    assert "max error:" in out and "time per query:" in out


def test_check_says_what_it_checks_and_how_far_it_is_unless_quiet():
    """Issue 26: a long check is not a silent wait (a line on stderr first, then rows done)."""
    args = ("check", DATA / "maze-32-32-2.map", DATA / "maze-32-32-2-even-1.scen")
    proc = run(*args)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.splitlines()
    assert lines[0].startswith("checking 230 rows of ") and "(field)" in lines[0]
    assert lines[-1].startswith("  230/230 rows checked")
    quiet = run(*args, "-q")
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert quiet.stdout.splitlines()[:3] == proc.stdout.splitlines()[:3]  # then the timing
    assert sum("230/230" in line for line in lines) == 1


def test_check_json_is_one_object():
    import json

    proc = run("check", DATA / "maze-32-32-2.map", DATA / "maze-32-32-2-even-1.scen", "--json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert (data["rows"], data["mismatches"], data["method"]) == (230, 0, "field")
    assert data["max_error"] < 1e-6 and data["shown"] == []


@pytest.mark.parametrize("method", ["field", "astar"])
def test_check_rows_reports_progress_up_to_every_row(method):
    from planning.movingai import read_map, read_scen
    from planning.verify import check_rows

    grid = read_map(DATA / "maze-32-32-2.map")
    rows = read_scen(DATA / "maze-32-32-2-even-1.scen", grid)
    seen: list[tuple[int, int]] = []
    check_rows(grid, rows, method=method, batch=8, progress=lambda d, t: seen.append((d, t)))
    done = [d for d, _ in seen]
    assert len(seen) > 2 and done == sorted(done) and seen[-1] == (len(rows), len(rows))
    assert {t for _, t in seen} == {len(rows)}


def test_check_mismatch_exits_1(tmp_path):
    lines = (DATA / "empty-16-16-random-1.scen").read_text().splitlines()
    fields = lines[3].split("\t")
    fields[8] = f"{float(fields[8]) + 0.5:.8f}"
    lines[3] = "\t".join(fields)
    scen = tmp_path / "wrong.scen"
    scen.write_text("\n".join(lines) + "\n")
    proc = run("check", DATA / "empty-16-16.map", scen)
    assert proc.returncode == 1
    assert "mismatches: 1" in proc.stdout and "wrong.scen:4:" in proc.stdout
    assert "max error: 0.5" in proc.stdout


def test_check_malformed_map_exits_2(tmp_path):
    bad = tmp_path / "bad.map"
    bad.write_text("type octile\nheight 2\nwidth 3\nmap\n...\n.?.\n")
    proc = run("check", bad, DATA / "empty-16-16-random-1.scen")
    _assert_one_line_error(proc, "bad.map:6:", "unknown map character '?'")


def test_check_scen_for_another_map_exits_2():
    proc = run("check", DATA / "den312d.map", DATA / "den520d-random-1.scen")
    _assert_one_line_error(proc, "den520d-random-1.scen:2:", "expected the map's width 65")


def test_missing_file_exits_2(tmp_path):
    proc = run("check", tmp_path / "nowhere.map", DATA / "empty-16-16-random-1.scen")
    _assert_one_line_error(proc, "nowhere.map", "No such file")


def test_path_astar_writes_csv(tmp_path):
    out = tmp_path / "p.csv"
    proc = run("path", DATA / "empty-16-16.map", "--from", "0,0", "--to", "3,1", "--out", out)
    assert proc.returncode == 0, proc.stderr
    assert "length: 3.41421356 cells" in proc.stdout
    rows = list(csv.DictReader(out.open()))
    assert (rows[0]["x"], rows[0]["y"], rows[-1]["x"], rows[-1]["y"]) == ("0", "0", "3", "1")
    assert len(rows) == 4  # three steps: two straight, one diagonal
    assert float(rows[-1]["x_m"]) == 3.5 and float(rows[-1]["y_m"]) == 1.5


def test_path_cell_size_scales_metres():
    proc = run("path", DATA / "empty-16-16.map", "--from", "0,0", "--to", "4,0", "--cell-m", "0.5")
    assert proc.returncode == 0 and "length: 4.00000000 cells = 2.000000 m" in proc.stdout


def test_path_ompl_repeats_across_processes(tmp_path):
    outs = []
    for i in range(2):
        out = tmp_path / f"o{i}.csv"
        proc = run("path", DATA / "room-32-32-4.map", "--from", "1,1", "--to", "30,30",
                   "--planner", "ompl", "--seed", "5", "--out", out)  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        outs.append(out.read_text())
    assert outs[0] == outs[1] and len(outs[0].splitlines()) > 3


def test_path_unreachable_exits_1(tmp_path):
    m = tmp_path / "split.map"
    m.write_text("type octile\nheight 2\nwidth 3\nmap\n.@.\n.@.\n")
    proc = run("path", m, "--from", "0,0", "--to", "2,1")
    assert proc.returncode == 1 and "no path" in proc.stdout


@pytest.mark.parametrize(
    ("frm", "fragment"),
    [("40,1", "start x=40 y=1 is outside the 16x16 map"), ("1,99", "outside")],
)
def test_path_outside_exits_2(frm, fragment):
    proc = run("path", DATA / "empty-16-16.map", "--from", frm, "--to", "1,1")
    _assert_one_line_error(proc, "empty-16-16.map", fragment)


def test_path_blocked_goal_exits_2():
    proc = run("path", DATA / "room-32-32-4.map", "--from", "1,1", "--to", "0,0")
    _assert_one_line_error(proc, "room-32-32-4.map", "goal x=0 y=0 is a blocked cell")


def test_bad_coordinates_are_a_usage_error():
    proc = run("path", DATA / "empty-16-16.map", "--from", "1;1", "--to", "1,1")
    assert proc.returncode == 2 and "expected X,Y" in proc.stderr and "Traceback" not in proc.stderr
