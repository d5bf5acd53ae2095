"""A picture of one run (issue 26): ``python -m desim.scenario --plot`` and
``python -m desim.trace plot``, the same PNG from a run and from its trace, and the run's trace
unchanged by the sampling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from PIL import Image

from desim.cli import main

ROOT = Path(__file__).parents[2]
PNG = b"\x89PNG\r\n\x1a\n"
RUN = ["--scenario", "tiny", "--seed", "2", "--horizon-slots", "40", "--policy", "greedy"]


def test_plot_draws_the_run_and_leaves_its_trace_unchanged(tmp_path, capsys):
    assert main([*RUN, "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)["digest"]
    png, trace = tmp_path / "run.png", tmp_path / "run.jsonl"
    assert main([*RUN, "--json", "--plot", str(png), "--trace", str(trace)]) == 0
    assert json.loads(capsys.readouterr().out)["digest"] == plain
    assert png.read_bytes().startswith(PNG) and Image.open(png).size[0] >= 800
    # the recorded trace gives the same picture
    again = tmp_path / "again.png"
    done = subprocess.run(
        [sys.executable, "-m", "desim.trace", "plot", str(trace), "--out", str(again)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == f"wrote {again}"
    assert again.read_bytes() == png.read_bytes()


def test_plot_refuses_the_twin_and_a_trace_it_cannot_reproduce(tmp_path, capsys):
    assert main([*RUN, "--twin", "--plot", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --plot") and err.count("\n") == 1
    assert main([*RUN, "--plot", str(tmp_path / "x.txt")]) == 2
    assert "not a .png" in capsys.readouterr().err
    trace = tmp_path / "run.jsonl"
    assert main([*RUN, "--trace", str(trace)]) == 0
    lines = trace.read_text().splitlines()
    first = json.loads(lines[0])
    first["seed"] = 3  # another seed's run: not this trace
    trace.write_text("\n".join([json.dumps(first, sort_keys=True), *lines[1:]]) + "\n")
    from desim.plot import trace_main

    assert trace_main(["plot", str(trace), "--out", str(tmp_path / "y.png")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("re-running tiny with greedy, seed 3")  # what it is doing
    assert len(err) == 2 and err[1].startswith("error: ") and "another trace" in err[1]
    assert not (tmp_path / "y.png").exists()
