"""The PPO/DTPPO trainer: GAE by hand, masked sampling, smoke training, determinism, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.actor_critic import ActorCritic
from agents.checkpoints import CheckpointError, load_checkpoint, save_checkpoint
from agents.collect import sample_actions
from agents.networks import ObsLayout
from agents.ppo import Args, compute_gae, train
from agents.shipped import LearnedPolicy
from desim.scenario import load_scenario


def test_gae_three_steps_by_hand():
    r = np.array([[1.0], [2.0], [3.0]])
    v = np.array([[0.5], [1.0], [1.5]])
    no = np.zeros((3, 1))
    adv, ret = compute_gae(r, v, no, np.array([2.0]), np.array([0.0]), 0.9, 0.8)
    # d2 = 3 + .9*2 - 1.5 = 3.3; d1 = 2 + .9*1.5 - 1 = 2.35; d0 = 1 + .9*1 - .5 = 1.4
    assert adv[:, 0] == pytest.approx([1.4 + 0.72 * (2.35 + 0.72 * 3.3), 2.35 + 0.72 * 3.3, 3.3])
    assert ret[:, 0] == pytest.approx(adv[:, 0] + v[:, 0])
    ended = np.array([[0.0], [0.0], [1.0]])  # the episode ended before step 2
    adv2, _ = compute_gae(r, v, ended, np.array([2.0]), np.array([0.0]), 0.9, 0.8)
    assert adv2[:, 0] == pytest.approx([1.4 + 0.72 * 1.0, 1.0, 3.3])


def test_masked_sampling_never_picks_a_masked_action():
    torch.manual_seed(0)
    model = ActorCritic(ObsLayout(2, 3, 1, 1), 5, 16)
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(4096, 6)
    mask = torch.rand(4096, 5) < 0.4
    mask[:, 4] = True
    mask[:7] = False
    mask[:7, 0] = True  # rows with only the first action valid
    with torch.no_grad():
        a = sample_actions(model.dist(obs, mask), gen)
    assert bool(mask[torch.arange(4096), a].all())
    assert (a[:7] == 0).all()


def _args(tmp_path, **kw):
    base = dict(
        scenario="tiny",
        total_steps=512,
        num_envs=2,
        num_steps=64,
        minibatch_size=64,
        update_epochs=2,
        out=str(tmp_path),
        progress=False,
        tensorboard=False,
    )
    base.update(kw)
    return Args(**base)


@pytest.mark.parametrize("algo", ["dtppo", "dtppo-noly", "drl"])
def test_smoke_training_gives_finite_losses(tmp_path, algo):
    result = train(_args(tmp_path / algo, algo=algo))
    assert result.global_step == 512 and result.iterations == 4
    for row in result.history:
        for key in ("pg_loss", "v_loss", "entropy"):
            assert np.isfinite(row[key])
    assert (tmp_path / algo / "log.csv").read_text().count("\n") == 5


def test_same_seed_same_losses(tmp_path):
    a = train(_args(tmp_path / "a", total_steps=1024, seed=3))
    b = train(_args(tmp_path / "b", total_steps=1024, seed=3))
    c = train(_args(tmp_path / "c", total_steps=1024, seed=4))
    keys = ("pg_loss", "v_loss", "entropy", "reward_mean")
    assert [[r[k] for k in keys] for r in a.history] == [[r[k] for k in keys] for r in b.history]
    assert [r["reward_mean"] for r in a.history] != [r["reward_mean"] for r in c.history]


@pytest.mark.parametrize("algo", ["dtppo", "drl"])
def test_worker_processes_give_the_in_process_losses(tmp_path, algo):
    """Envs in two worker processes (agents.vec) roll out exactly what they do in-process."""
    keys = ("pg_loss", "v_loss", "entropy", "reward_mean", "completion_pct")
    a = train(_args(tmp_path / "a", algo=algo, total_steps=768, num_envs=3, seed=2))
    b = train(_args(tmp_path / "b", algo=algo, total_steps=768, num_envs=3, seed=2, workers=2))
    assert len(a.history) == 4  # 768 steps of 3 envs x 64
    rows = [[r.get(k) for k in keys] for r in a.history]
    assert rows == [[r.get(k) for k in keys] for r in b.history]


def test_learned_policy_acts_greedily_only_for_work_conserving_ppo(tmp_path):
    from desim.sim import Simulation

    sc = load_scenario("tiny")
    wc = train(_args(tmp_path / "wc", total_steps=256))
    old = train(_args(tmp_path / "old", total_steps=256, work_conserving=False))
    greedy, sampled = LearnedPolicy(wc.checkpoint, sc), LearnedPolicy(old.checkpoint, sc)
    assert greedy.deterministic and greedy.work_conserving
    assert not sampled.deterministic and not sampled.work_conserving
    sim = Simulation(sc, seed=3)
    d = sim.run_until_decision()
    picks = set()
    for seed in range(20):  # the argmax ignores the seed
        greedy.reset(seed)
        picks.add(greedy.act(d))
    assert len(picks) == 1 and d.conserving_mask()[picks.pop()]


def test_checkpoint_round_trip_and_resume(tmp_path):
    result = train(_args(tmp_path / "run"))
    sc = load_scenario("tiny")
    policy = LearnedPolicy(result.checkpoint, sc)
    data = load_checkpoint(result.checkpoint)
    model = ActorCritic(ObsLayout(*data["layout"]), data["n_actions"], data["hidden"])
    model.actor.load_state_dict(data["actor"])
    for name, p in model.actor.state_dict().items():
        assert torch.equal(p, policy.net.state_dict()[name])
    resumed = train(
        _args(tmp_path / "run2", total_steps=1024, resume=str(tmp_path / "run" / "checkpoint.pt"))
    )
    assert resumed.global_step == 1024 and len(resumed.history) == 4


def test_bad_checkpoints_raise_checkpoint_error(tmp_path):
    sc = load_scenario("tiny")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="junk.pt: not a readable checkpoint"):
        LearnedPolicy(junk, sc)
    with pytest.raises(CheckpointError, match="checkpoint file not found"):
        LearnedPolicy(tmp_path / "missing.pt", sc)
    other = tmp_path / "other.pt"
    save_checkpoint(
        other, {"algo": "dtppo", "obs_dim": 3, "n_actions": 2, "hidden": 4, "actor": {}}
    )
    with pytest.raises(CheckpointError, match="observations of size 3"):
        LearnedPolicy(other, sc)
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="not a checkpoint dictionary"):
        LearnedPolicy(tmp_path / "list.pt", sc)
    torch.save({"format": "x"}, tmp_path / "field.pt")
    with pytest.raises(CheckpointError, match="missing field 'algo'"):
        LearnedPolicy(tmp_path / "field.pt", sc)


class _OneStepEnvs:
    """Two envs whose episodes end (truncate) every second step, reward 1, 60 s a step."""

    n, n_actions = 2, 3

    def __init__(self):
        self.scenario = load_scenario("tiny")
        self.t = 0

    def reset(self, idx, seeds, snapshots=None):
        return [np.full(4, 0.5, np.float32) for _ in idx]

    def masks(self):
        return np.ones((self.n, self.n_actions), bool)

    def step(self, actions):
        from agents.vec import Step

        self.t += 1
        end = self.t % 2 == 0
        obs = np.full(4, float(self.t), np.float32)
        return [Step(obs, 1.0, end, {} if end else None, 60.0, self.masks()[0])] * self.n


class _ConstCritic(torch.nn.Module):
    """value(obs) = 10 * obs[0]; uniform actor."""

    def value(self, obs):
        return 10.0 * obs[:, 0]

    def dist(self, obs, mask):
        return torch.distributions.Categorical(logits=torch.zeros(obs.shape[0], 3))


@pytest.mark.parametrize("bootstrap", [True, False])
def test_truncation_is_bootstrapped_with_the_value_of_the_last_observation(bootstrap):
    from agents.collect import Collector

    args = Args(scenario="tiny", bootstrap_truncation=bootstrap)
    col = Collector(_OneStepEnvs(), [1, 2], args)
    roll, _last_v, _last_d = col.collect(_ConstCritic(), 4, torch.Generator().manual_seed(0))
    disc = args.gamma ** (60.0 / col.slot_s)
    # steps 0 and 2 go on (reward 1); steps 1 and 3 truncate at obs t = 2 and 4
    assert roll.rewards[0] == pytest.approx([1.0, 1.0])
    expected = [1.0 + disc * 10.0 * 2.0, 1.0 + disc * 10.0 * 4.0] if bootstrap else [1.0, 1.0]
    assert roll.rewards[1, 0] == pytest.approx(expected[0], rel=1e-5)
    assert roll.rewards[3, 1] == pytest.approx(expected[1], rel=1e-5)
    assert roll.dones[2].tolist() == [1.0, 1.0]  # the episode boundary stays (no value across)
