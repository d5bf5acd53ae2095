"""``python -m web_viewer`` and ``python -m desim.scenario --view``: the URL is printed and
served; bad input is one line ``error: ...`` and exit status 2."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import pytest

from desim import cli as desim_cli
from web_viewer.cli import main as viewer_main

ROOT = Path(__file__).parents[2]


def _run(*args: str, module: str = "web_viewer") -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", module, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=120,
    )


def _one_error_line(done: subprocess.CompletedProcess, *words: str) -> str:
    assert done.returncode == 2, (done.stdout, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


def _in_process(capsys, *args: str) -> subprocess.CompletedProcess:
    """The viewer's main() here (faster than a process), as a finished command."""
    try:
        code = viewer_main(list(args))
    except SystemExit as stop:
        code = int(stop.code)
    out = capsys.readouterr()
    return subprocess.CompletedProcess(args, code, out.out, out.err)


def _serve(*args: str):
    """Start the command, wait for its URL line; (process, url)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "web_viewer", *args, "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(90)
    if not line or "http://" not in line[0]:
        proc.kill()
        raise AssertionError(f"no URL printed: {line} {proc.stderr.read()}")
    url = line[0].split("open ", 1)[1].split()[0]
    return proc, url


def _stop(proc: subprocess.Popen) -> int:
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_live_command_prints_its_url_and_serves_the_page():
    proc, url = _serve("--scenario", "tiny", "--seed", "2", "--speed", "30")
    try:
        assert url.startswith("http://127.0.0.1:")  # localhost unless told otherwise
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200 and b"<html" in resp.read().lower()
    finally:
        assert _stop(proc) == 0
    # issue 26: the wait before the URL is not silent (a line on stderr, hidden by -q)
    err = proc.stderr.read()
    assert err.startswith("starting the live view of tiny (2 robots, seed 2)"), err
    quiet, _ = _serve("--scenario", "tiny", "--seed", "2", "-q")
    assert _stop(quiet) == 0
    assert "starting the live view" not in quiet.stderr.read()


def test_the_replay_command_serves_a_trace_written_by_desim(tmp_path):
    trace = tmp_path / "run.jsonl"
    done = _run(
        "--scenario",
        "tiny",
        "--seed",
        "1",
        "--trace",
        str(trace),
        "--json",
        module="desim.scenario",
    )
    assert done.returncode == 0, done.stderr
    proc, url = _serve("--trace", str(trace))
    try:
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200
    finally:
        assert _stop(proc) == 0


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--scenario", "no_such_yard"), ("scenario 'no_such_yard'",)),
        (("--scenario", "tiny", "--policy", "no_such_policy"), ("no_such_policy",)),
        (("--speed", "0"), ("--speed",)),
        (("--seed", "-3"), ("--seed",)),
        (("--port", "70000"), ("--port",)),
        (("--speed", "fast"), ("--speed",)),
        (("--sync-s", "-1"), ("--sync-s",)),
        (("--sync-s", "inf"), ("--sync-s",)),
        (("--sync-loss", "1.5"), ("--sync-loss", "probability")),
        (("--sync-latency-s", "-2"), ("--sync-latency-s",)),
    ],
)
def test_bad_input_is_one_error_line_and_status_2(capsys, args, words):
    _one_error_line(_in_process(capsys, *args), *words)


def test_a_port_in_use_is_an_error_not_another_port(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        _one_error_line(
            _run("--scenario", "tiny", "--port", str(port)), "--port", str(port), "in use"
        )


def test_unreadable_traces_are_errors(tmp_path, capsys):
    missing = tmp_path / "missing.jsonl"
    _one_error_line(_in_process(capsys, "--trace", str(missing)), "--trace", "cannot read")
    garbage = tmp_path / "garbage.jsonl"
    garbage.write_text('{"event": "leg_start", "t": 1}\nnot json\n')
    _one_error_line(_in_process(capsys, "--trace", str(garbage)), "--trace", "garbage.jsonl:1")
    empty = tmp_path / "empty.jsonl"
    empty.write_text("")
    _one_error_line(_in_process(capsys, "--trace", str(empty)), "run_start")
    binary = tmp_path / "binary.jsonl"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 10)
    _one_error_line(_in_process(capsys, "--trace", str(binary)), "--trace")


def test_a_trace_of_another_station_is_refused(tmp_path):
    trace = tmp_path / "big.jsonl"
    done = _run(
        "--scenario",
        "gas_station",
        "--horizon-slots",
        "60",
        "--trace",
        str(trace),
        "--json",
        module="desim.scenario",
    )
    assert done.returncode == 0, done.stderr
    _one_error_line(_run("--trace", str(trace), "--scenario", "tiny"), "inspection point", "tiny")


def test_desim_view_hands_over_to_the_viewer_with_scenario_policy_and_seed(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "execv", lambda exe, argv: calls.append((exe, argv)))
    assert (
        desim_cli.main(["--view", "--scenario", "tiny", "--policy", "random", "--seed", "5"]) == 0
    )
    assert calls == [
        (
            sys.executable,
            [
                sys.executable,
                "-m",
                "web_viewer",
                "--scenario",
                "tiny",
                "--policy",
                "random",
                "--seed",
                "5",
            ],
        )
    ]
    calls.clear()
    assert desim_cli.main(["--view"]) == 0
    assert calls[0][1] == [
        sys.executable,
        "-m",
        "web_viewer",
        "--scenario",
        desim_cli.DEFAULT_SCENARIO,
    ]


def test_desim_view_really_runs_the_viewer_and_refuses_options_it_cannot_pass():
    # the viewer's own error proves the hand-over happened
    _one_error_line(
        _run("--view", "--scenario", "no_such_yard", module="desim.scenario"), "no_such_yard"
    )
    _one_error_line(_run("--view", "--json", module="desim.scenario"), "--view", "--json")
    # the scenario options reach the live view (issue 16): its own error names the option
    _one_error_line(
        _run("--view", "--scenario", "tiny", "--robots", "0", module="desim.scenario"),
        "--robots",
        "robots.count",
    )
    _one_error_line(
        _run("--view", "--scenario", "tiny", "--port", "70000", module="desim.scenario"), "--port"
    )


def test_desim_view_passes_every_scenario_option_and_the_port(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "execv", lambda exe, argv: calls.append(argv))
    argv = ["--view", "--scenario", "tiny", "--robots", "3", "--rate", "0.8", "--set"]
    argv += ["lyapunov.v=10", "--horizon-slots", "12", "--port", "8123", "--seed", "4", "-v"]
    assert desim_cli.main(argv) == 0
    assert calls[0][3:] == [
        "--scenario", "tiny", "--horizon-slots", "12", "--robots", "3", "--rate", "0.8",
        "--set", "lyapunov.v=10", "--seed", "4", "--port", "8123", "-v",
    ]  # fmt: skip


def test_viewer_builds_the_variant_the_options_ask_for():
    from web_viewer.cli import _live_scenario, _parser

    args = _parser().parse_args(["--scenario", "tiny", "--robots", "3", "--set", "lyapunov.v=7"])
    scenario = _live_scenario(args)
    assert scenario.robots.count == 3 and scenario.lyapunov.v == 7


def test_a_replay_of_a_shorter_run_is_no_variant_but_other_robots_are(tmp_path, capsys):
    """Issue 26: --horizon-slots changes only the run's length, which the trace carries."""
    from web_viewer.cli import load_timeline

    short = tmp_path / "short.jsonl"
    assert (
        desim_cli.main(["--scenario", "tiny", "--horizon-slots", "7", "--trace", str(short)]) == 0
    )
    other = tmp_path / "other.jsonl"
    assert desim_cli.main(["--scenario", "tiny", "--robots", "1", "--trace", str(other)]) == 0
    capsys.readouterr()
    notes: list[str] = []
    load_timeline(str(short), None, notes)
    assert not [n for n in notes if "variant" in n], notes
    load_timeline(str(other), None, notes)
    assert [n for n in notes if "variant" in n], notes
