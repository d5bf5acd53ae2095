"""Training arguments have one source: each trainer's ``Args`` dataclass gives the library's
checks, the command line's flags (help, default, range) and what the runner trains with."""

from __future__ import annotations

import csv
import dataclasses
import re
import shlex
from pathlib import Path

import numpy as np
import pytest
import torch

from agents import dqn, ppo
from agents.actor_critic import ActorCritic, checkpoint_dict
from agents.options import ArgsError, UsageError, flag_of
from agents.train import main, parse_args, train, train_args

ROOT = Path(__file__).parents[2]
TINY = ["--scenario", "tiny", "--no-progress"]
SMALL = {"scenario": "tiny", "total_steps": 128, "num_envs": 2, "progress": False}


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as stop:
        main([*argv, "--help"])
    assert stop.value.code == 0
    return " ".join(capsys.readouterr().out.split())  # argparse wraps lines


@pytest.mark.parametrize(("algo", "cls"), [("dtppo", ppo.Args), ("ddqn", dqn.Args)])
def test_every_field_is_a_flag_with_its_help_and_default(capsys, algo, cls):
    text = _help(capsys, "--algo", algo)
    fields = dataclasses.fields(cls)
    for f in fields:
        assert flag_of(f) in text, flag_of(f)
    assert text.count("(default: ") == len(fields)  # each field's (algo: the --algo flag's)
    assert "--total-steps N physical environment steps (decisions), rounded" in text
    assert "(default: 60000)" in text
    args = parse_args(["--algo", algo])
    assert args == cls(algo=algo)  # nothing given: the dataclass defaults, nothing else


def test_every_field_reaches_the_args_from_its_flag():
    argv = ["--algo", "drl", "--num-steps", "32", "--gamma", "0.99", "--no-time-discount"]
    argv += ["--twin-ratio", "0.5", "--charge-below-frac", "none", "--checkpoint-every", "3"]
    argv += ["--set", "lyapunov.v=10", "--set", "tasks.preempt=true", "--d-model", "16"]
    args = parse_args(argv)
    assert isinstance(args, ppo.Args) and args.algo == "drl" and args.num_steps == 32
    assert args.gamma == 0.99 and args.time_discount is False and args.twin_ratio == 0.5
    assert args.charge_below_frac is None and args.checkpoint_every == 3 and args.d_model == 16
    assert args.overrides == {"lyapunov.v": 10, "tasks.preempt": True}
    q = parse_args(["--algo", "dqn", "--lr", "1e-3", "--eps-end", "0.1", "--buffer-size", "99"])
    assert isinstance(q, dqn.Args) and (q.lr, q.eps_end, q.buffer_size) == (1e-3, 0.1, 99)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--total-steps", "-5"], "--total-steps: -5: must be at least 1"),
        (["--total-steps", "0"], "--total-steps: 0: must be at least 1"),
        (["--total-steps", "3.5"], "--total-steps: '3.5': not a whole number"),
        (["--num-envs", "abc"], "--num-envs: 'abc': not a whole number"),
        (["--gamma", "2"], "--gamma: 2.0: must be at most 1.0"),
        (["--lr-actor", "nan"], "--lr-actor: nan: not a finite number"),
        (["--net", "mlp"], "--net: 'mlp': must be one of slot, set"),
        (["--d-model", "30"], "--d-model: 30: must be a multiple of 4"),
        (["--checkpoint-every", "0"], "--checkpoint-every: 0: must be at least 1"),
        (["--algo", "ppo"], "--algo: 'ppo': must be one of dtppo, dtppo-noly, drl, dqn, ddqn"),
        (["--algo", "dqn", "--target-every", "0"], "--target-every: 0: must be at least 1"),
        (["--algo", "dqn", "--workers", "2"], "--workers: PPO algos only"),
        (["--algo", "dqn", "--resume", "x.pt"], "--resume: PPO algos only"),
        (["--algo", "dqn", "--randomise"], "--randomise: PPO algos only"),
        (["--lr", "1e-3"], "--lr: DQN algos only"),
        (["--set", "junk"], "--set: 'junk' is not FIELD=VALUE"),
    ],
)
def test_a_bad_value_is_one_error_line_naming_the_flag(tmp_path, capsys, argv, message):
    assert main([*TINY, *argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {message}\n"
    assert not (tmp_path / "policy.pt").exists()


def test_the_library_checks_the_same_ranges():
    with pytest.raises(ArgsError, match="total_steps: -5: must be at least 1") as caught:
        ppo.Args(total_steps=-5)
    assert caught.value.field == "total_steps"
    with pytest.raises(ArgsError, match="eps_fraction: 1.5: must be at most 1.0"):
        dqn.Args(eps_fraction=1.5)
    with pytest.raises(ArgsError, match="num_envs: '4': not a whole number"):
        ppo.Args(num_envs="4")  # type: ignore[arg-type]
    with pytest.raises(ArgsError, match="algo: 'dqn' given to train, but its args say 'ddqn'"):
        train("dqn", dqn.Args())
    with pytest.raises(TypeError, match="agents.dqn.Args"):
        train("dqn", ppo.Args())  # type: ignore[arg-type]
    assert train_args("dqn", seed=3) == dqn.Args(algo="dqn", seed=3)


def _set_checkpoint(path: Path) -> Path:
    from agents.checkpoints import save_checkpoint
    from agents.set_obs import SetLayout
    from desim.scenario import load_scenario

    slots = load_scenario("tiny").tasks.candidates
    model = ActorCritic(SetLayout(6, slots), slots + 2, 64, 16, 1)
    made = ppo.Args(scenario="tiny", net="set", max_robots=6, d_model=16, layers=1)
    save_checkpoint(path, checkpoint_dict(model, made, 0, 0))
    return path


def test_args_stay_as_given_and_resolved_says_what_the_run_implies(tmp_path):
    drl = ppo.Args(algo="drl", scenario="tiny", seed=2)
    assert drl.actor_data == "twin" and drl.out is None  # as given, not rewritten
    done = drl.resolved()
    assert (done.actor_data, done.critic_data, done.out) == ("phys", "phys", "runs/drl-tiny-s2")
    assert drl.actor_data == "twin" and done.resolved() == done
    warm = ppo.Args(scenario="tiny", init=str(_set_checkpoint(tmp_path / "set.pt")))
    implied = warm.resolved()
    assert (implied.net, implied.max_robots, implied.d_model, implied.layers) == ("set", 6, 16, 1)
    assert (warm.net, warm.max_robots, warm.d_model, warm.layers) == ("slot", 8, 32, 2)
    assert dqn.Args(algo="dqn").resolved().out == "runs/dqn-gas_station-s0"


def test_training_leaves_the_args_as_given_and_records_the_run(tmp_path):
    import json

    from agents.checkpoints import load_checkpoint

    args = train_args("drl", **SMALL, num_steps=64, update_epochs=1, tensorboard=False)
    args = dataclasses.replace(args, out=str(tmp_path))
    given = dataclasses.replace(args)
    result = train("drl", args)
    assert args == given
    stored = json.loads(load_checkpoint(result.checkpoint)["args"])
    assert stored == dataclasses.asdict(args.resolved()) and stored["actor_data"] == "phys"


def test_dqn_logs_its_own_columns(tmp_path):
    args = train_args("dqn", **SMALL, learning_starts=1000, batch_size=16, train_every=16)
    args = dataclasses.replace(args, total_steps=2048, out=str(tmp_path))
    result = train("dqn", args)
    with open(result.log_csv, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == dqn.LOG_COLUMNS
    assert {"epsilon", "td_loss"} <= set(rows[0]) and not {"entropy", "v_loss"} & set(rows[0])
    assert len(rows) == 1 and float(rows[0]["epsilon"]) == pytest.approx(args.eps_end)
    assert np.isfinite(float(rows[0]["td_loss"])) and np.isfinite(float(rows[0]["reward_mean"]))
    assert result.history[0]["td_loss"] == pytest.approx(float(rows[0]["td_loss"]))


def test_the_experiment_runner_trains_through_the_library(tmp_path, monkeypatch, capsys):
    from agents.experiments import executors

    calls = []

    def fake_train(algo, args):
        calls.append((algo, args))
        Path(args.out).mkdir(parents=True)
        torch.save({}, Path(args.out) / "policy.pt")

    monkeypatch.setattr("agents.train.train", fake_train)
    payload = {
        "kind": "train",
        "key": "k",
        "algo": "dqn",
        "train_seed": 2,
        "total_steps": 4096,
        "dir": str(tmp_path),
        "scenario": "tiny",
        "horizon_slots": 40,
        "rate": 0.5,
        "robots": None,
    }
    assert executors.run_job(payload)
    assert calls == [
        (
            "dqn",
            dqn.Args(
                algo="dqn",
                scenario="tiny",
                seed=2,
                total_steps=4096,
                horizon_slots=40,
                rate=0.5,
                out=str(tmp_path / "run"),
                progress=False,
            ),
        )
    ]
    with pytest.raises(RuntimeError, match="training dqn seed 2 failed: total_steps: -1"):
        executors.run_job({**payload, "total_steps": -1})


def _script_commands(path: Path, algo: str, module: str = "agents.train") -> list[list[str]]:
    """The ``python -m MODULE`` commands of a shell script, its variables filled in."""
    text = path.read_text().replace("\\\n", " ")
    values = {"algo": algo, "s": "tiny", "k": "1", "ppo_steps": "8192", "out": "runs/x"}
    values.update({"1": algo, "2": "tiny", "3": "1", "4": "40000"})  # train_checkpoints.sh
    commands = []
    for line in text.splitlines():
        if f"python -m {module} " in line:
            line = line.split(f"python -m {module} ", 1)[1].split(">")[0]
            line = re.sub(r"\$\{?(\w+)\}?", lambda m: values[m.group(1)], line)
            commands.append(shlex.split(line))
    return commands


def test_the_heavy_training_script_still_parses():
    ppo_cmd, dqn_cmd = _script_commands(ROOT / "tools/train_heavy.sh", "dtppo")
    run = parse_args(ppo_cmd)
    assert isinstance(run, ppo.Args) and run.progress is False
    assert (run.net, run.randomise, run.reward_norm) == ("set", True, True)
    assert (run.critic_warmup, run.lr_actor, run.workers, run.total_steps) == (2, 1e-4, 2, 8192)
    assert (run.init, run.out) == ("runs/x/imit-b-tiny-s1/policy.pt", "runs/x/dtppo-tiny-s1")
    dqn_cmd = _script_commands(ROOT / "tools/train_heavy.sh", "ddqn")[1]
    q = parse_args(dqn_cmd)
    assert isinstance(q, dqn.Args) and (q.algo, q.total_steps, q.seed) == ("ddqn", 40000, 1)


def test_the_heavy_scripts_imitation_flags_still_parse(capsys):
    from agents import imitation

    first, second = _script_commands(ROOT / "tools/train_heavy.sh", "", "agents.imitation")
    a, b = imitation.parse_args(first), imitation.parse_args(second)
    assert (a.teacher, a.episodes, a.rounds, a.workers, a.init) == ("nearest", 12, 2, 2, "")
    assert (b.teacher, b.teacher_base, b.rounds) == ("lookahead", "nearest", 1)
    assert b.init == "runs/x/imit-a-tiny-s1/policy.pt" and b.out == "runs/x/imit-b-tiny-s1"
    assert imitation.main(["--beta", "2"]) == 2
    assert capsys.readouterr().err == "error: --beta: 2.0: must be at most 1.0\n"
    assert imitation.main(["--no-randomise", "--episodes", "0"]) == 2
    assert capsys.readouterr().err == "error: --episodes: 0: must be at least 1\n"
    with pytest.raises(SystemExit):
        imitation.main(["--help"])
    assert "--randomise, --no-randomise" in capsys.readouterr().out


@pytest.mark.parametrize("algo", ["dtppo", "dtppo-noly", "drl", "dqn", "ddqn"])
def test_the_checkpoint_script_still_parses(algo):
    (argv,) = _script_commands(ROOT / "tools/train_checkpoints.sh", algo)
    args = parse_args(argv)
    assert (args.algo, args.scenario, args.seed, args.total_steps) == (algo, "tiny", 1, 40000)
    assert args.out == f"runs/x/{algo}-tiny-s1" and args.progress is False


def test_usage_error_is_a_value_error():
    with pytest.raises(UsageError, match="--seed: -1: must be at least 0"):
        parse_args(["--seed", "-1"])


def test_device_is_no_option_and_checkpoints_that_record_it_still_load(tmp_path, capsys):
    """--device was recorded but never used (training runs on the CPU): the flag is gone,
    and a checkpoint whose recorded args carry it (every shipped one) still loads."""
    import json

    from agents.checkpoints import load_checkpoint
    from agents.learned_policy import LearnedPolicy
    from agents.shipped import shipped_checkpoint
    from desim.scenario import load_scenario

    with pytest.raises(SystemExit) as stop:  # argparse: an unknown flag
        main([*TINY, "--device", "cpu", "--out", str(tmp_path)])
    assert stop.value.code == 2
    assert "--device" in capsys.readouterr().err
    assert not any(
        f.name == "device" for cls in (ppo.Args, dqn.Args) for f in dataclasses.fields(cls)
    )
    path = shipped_checkpoint("ddqn", "gas_station")
    assert json.loads(load_checkpoint(path)["args"])["device"] == "cpu"
    LearnedPolicy(path, load_scenario("gas_station"))
