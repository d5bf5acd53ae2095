"""The README's training and evaluation commands, on a small budget, and their errors."""

from __future__ import annotations

import json

from agents.evaluate import main as evaluate_main
from agents.train import main as train_main


def test_train_then_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    assert (
        train_main(
            [
                "--scenario",
                "tiny",
                "--algo",
                "dtppo",
                "--total-steps",
                "512",
                "--num-envs",
                "2",
                "--seed",
                "1",
                "--out",
                str(out),
                "--no-progress",
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert f"checkpoint {out / 'policy.pt'}" in printed
    assert (
        evaluate_main(
            [
                "--checkpoint",
                str(out / "policy.pt"),
                "--scenario",
                "tiny",
                "--seeds",
                "100-102",
                "--json",
            ]
        )
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["seeds"] == [100, 101, 102] and len(data["runs"]) == 3
    assert 0.0 <= data["summary"]["completion_pct"][0] <= 100.0


def test_evaluate_a_registered_policy_prints_intervals(capsys):
    assert evaluate_main(["--policy", "greedy", "--scenario", "tiny", "--seeds", "1,2,3"]) == 0
    out = capsys.readouterr().out
    assert "completion rate (%)" in out and "+-" in out


def test_bad_input_exits_2(tmp_path, capsys):
    assert evaluate_main(["--checkpoint", str(tmp_path / "none.pt"), "--scenario", "tiny"]) == 2
    assert "checkpoint file not found" in capsys.readouterr().err
    assert evaluate_main(["--policy", "nope", "--scenario", "tiny"]) == 2
    assert "policy 'nope': unknown" in capsys.readouterr().err
    assert train_main(["--scenario", "nowhere", "--total-steps", "10", "--out", str(tmp_path)]) == 2
    assert "scenario 'nowhere'" in capsys.readouterr().err
