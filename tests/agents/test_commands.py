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
    bad_rate = ["--scenario", "tiny", "--rate", "-1", "--out", str(tmp_path / "r")]
    assert train_main(bad_rate) == 2
    assert "tasks.routine_rate_per_min" in capsys.readouterr().err
    assert train_main(["--scenario", "tiny", "--workers", "-1", "--out", str(tmp_path)]) == 2
    assert "--workers" in capsys.readouterr().err


def test_train_at_another_rate_and_fleet_records_it(tmp_path, capsys):
    from agents.checkpoints import load_checkpoint

    out = tmp_path / "q"
    argv = ["--scenario", "tiny", "--algo", "dqn", "--rate", "0.5", "--robots", "3"]
    argv += ["--set", "lyapunov.v=10", "--set", "lyapunov.reward_scale=2.5"]
    argv += ["--total-steps", "300", "--num-envs", "2", "--out", str(out), "--no-progress"]
    assert train_main(argv) == 0
    args = json.loads(load_checkpoint(out / "policy.pt")["args"])
    assert args["rate"] == 0.5 and args["robots"] == 3
    assert args["overrides"] == {"lyapunov.v": 10, "lyapunov.reward_scale": 2.5}
    assert train_main(["--scenario", "tiny", "--set", "junk", "--out", str(out)]) == 2
    assert "--set: 'junk' is not FIELD=VALUE" in capsys.readouterr().err
    assert train_main(["--scenario", "tiny", "--set", "lyapunov.nope=1", "--out", str(out)]) == 2
    assert "lyapunov.nope" in capsys.readouterr().err


# ---------------------------------------------------------------- issue 16 regressions


def test_evaluate_takes_the_scenario_options(capsys):
    argv = ["--policy", "greedy", "--scenario", "tiny", "--seeds", "1", "--json"]
    assert evaluate_main([*argv, "--robots", "3", "--rate", "0.8", "--horizon-slots", "9"]) == 0
    run = json.loads(capsys.readouterr().out)["runs"][0]
    assert run["robots"] == 3 and run["horizon_min"] == 9.0
    assert evaluate_main([*argv, "--set", "robots.count=1"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["robots"] == 1
    assert evaluate_main([*argv, "--robots", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --robots: ") and "robots.count" in err


def test_a_checkpoint_trained_at_six_robots_evaluates_at_six(tmp_path, capsys):
    out = tmp_path / "m6"
    argv = ["--scenario", "tiny", "--algo", "dqn", "--robots", "6", "--total-steps", "200"]
    assert train_main([*argv, "--num-envs", "1", "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    ev = ["--checkpoint", str(out / "policy.pt"), "--scenario", "tiny", "--robots", "6"]
    assert evaluate_main([*ev, "--seeds", "100", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["robots"] == 6


def test_evaluate_with_workers_gives_the_same_runs(capsys):
    argv = ["--policy", "random", "--scenario", "tiny", "--seeds", "1-3", "--json"]
    assert evaluate_main(argv) == 0
    alone = json.loads(capsys.readouterr().out)
    assert evaluate_main([*argv, "--workers", "2"]) == 0
    assert json.loads(capsys.readouterr().out) == alone
    assert evaluate_main([*argv, "--workers", "-1"]) == 2
    assert capsys.readouterr().err.startswith("error: --workers: ")


def test_bad_seeds_name_the_option(capsys):
    for bad in ("abc", "5-1", "1,x", ","):
        assert evaluate_main(["--policy", "greedy", "--scenario", "tiny", "--seeds", bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: --seeds: ") and err.count("\n") == 1, err


def test_a_step_count_below_one_is_refused(tmp_path, capsys):
    """Issue #16: --total-steps -5 trained 512 steps."""
    for bad in ("-5", "0"):
        assert train_main(["--scenario", "tiny", "--total-steps", bad, "--out", str(tmp_path)]) == 2
        assert capsys.readouterr().err == f"error: --total-steps: {bad}: must be at least 1\n"
    assert not (tmp_path / "policy.pt").exists()


def test_total_steps_is_rounded_to_whole_iterations_and_the_command_says_so(tmp_path, capsys):
    """Issue #16: 3000 steps became 2560 and 100 became 512 without a word."""
    small = ["--scenario", "tiny", "--algo", "drl", "--num-envs", "1", "--no-progress"]
    assert train_main([*small, "--total-steps", "300", "--out", str(tmp_path / "a")]) == 0
    captured = capsys.readouterr()
    assert "note: --total-steps 300 trains 256 steps: 2 iterations of 1 env x 128 steps" in (
        captured.err
    )
    assert "rounded down to whole iterations, at least one" in captured.err
    assert "steps 256 in" in captured.out
    assert train_main([*small, "--total-steps", "100", "--out", str(tmp_path / "b")]) == 0
    captured = capsys.readouterr()
    assert "note: --total-steps 100 trains 128 steps" in captured.err
    assert "steps 128 in" in captured.out
    assert train_main([*small, "--total-steps", "128", "--out", str(tmp_path / "c")]) == 0
    assert "note:" not in capsys.readouterr().err  # a whole number of iterations: no note


def test_quiet_turns_the_training_progress_bar_off(monkeypatch, capsys):
    import agents.train as train_cli

    seen = []

    def fake_train(algo, args):
        seen.append(args.progress)
        raise ValueError("stop here")

    monkeypatch.setattr(train_cli, "train", fake_train)
    try:
        assert train_cli.main(["--scenario", "tiny", "--total-steps", "512"]) == 2
        assert train_cli.main(["--scenario", "tiny", "--total-steps", "512", "--quiet"]) == 2
    finally:
        from desim.options import configure_logging

        configure_logging()
    assert seen == [True, False]
