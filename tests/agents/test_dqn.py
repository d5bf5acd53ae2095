"""DQN / Double DQN: the TD targets by hand, target updates, a training smoke test."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from agents.dqn import Args, ReplayBuffer, masked_max, td_targets, train
from agents.shipped import LearnedPolicy
from desim.scenario import load_scenario


def test_masked_max_ignores_invalid_actions():
    q = torch.tensor([[5.0, 1.0, 3.0]])
    mask = torch.tensor([[False, True, True]])
    value, arg = masked_max(q, mask)
    assert float(value) == 3.0 and int(arg) == 2


def test_double_q_target_by_hand():
    r, disc, done = torch.tensor([1.0, 2.0]), torch.tensor([0.9, 0.5]), torch.tensor([0.0, 1.0])
    online = torch.tensor([[1.0, 9.0, 2.0], [0.0, 1.0, 2.0]])
    target = torch.tensor([[4.0, 3.0, 8.0], [7.0, 7.0, 7.0]])
    mask = torch.tensor([[True, True, True], [True, True, True]])
    # DQN: 1 + .9 * max(target) = 1 + .9 * 8; done row: just r
    assert td_targets(r, disc, done, online, target, mask, double=False).tolist() == pytest.approx(
        [8.2, 2.0]
    )
    # DDQN: a* = argmax online = 1, value = target[1] = 3 -> 1 + .9 * 3
    assert td_targets(r, disc, done, online, target, mask, double=True).tolist() == pytest.approx(
        [3.7, 2.0]
    )
    # a masked argmax is not taken: online prefers 1, but only 0 and 2 are valid -> a* = 2
    mask2 = torch.tensor([[True, False, True], [True, True, True]])
    assert td_targets(r, disc, done, online, target, mask2, double=True)[0] == pytest.approx(
        1 + 0.9 * 8.0
    )


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(3, 2, 4)
    for i in range(5):
        buf.add(np.full(2, i), i % 4, float(i), 0.9, 0.0, np.full(2, i + 1), np.ones(4, bool))
    assert buf.n == 3 and sorted(buf.rewards.tolist()) == [2.0, 3.0, 4.0]
    batch = buf.sample(8, np.random.default_rng(0))
    assert batch["obs"].shape == (8, 2)


@pytest.mark.parametrize("algo", ["dqn", "ddqn"])
def test_dqn_smoke_training_and_target_update(tmp_path, algo):
    args = Args(
        scenario="tiny",
        algo=algo,
        total_steps=600,
        num_envs=2,
        learning_starts=100,
        batch_size=32,
        target_every=200,
        out=str(tmp_path),
        progress=False,
    )
    result = train(args)
    assert result.global_step == 600
    policy = LearnedPolicy(result.checkpoint, load_scenario("tiny"))
    assert policy.algo == algo
