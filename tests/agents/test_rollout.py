"""Independent rollouts (agents.rollout, ``Args.rollout="independent"``): one seed gives one
run, whatever the number of worker processes; a worker that dies or raises is an error."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import torch

from agents.actor_critic import ActorCritic
from agents.checkpoints import load_checkpoint
from agents.env import observation_layout
from agents.networks import SlotScorerNumpy
from agents.ppo import Args, env_specs, train
from agents.rollout import RolloutPool, WorkerError

KEYS = ("pg_loss", "v_loss", "entropy", "reward_mean", "completion_pct")


def _args(tmp_path, **kw):
    base = dict(
        scenario="tiny",
        total_steps=384,
        num_envs=3,
        num_steps=64,
        minibatch_size=64,
        update_epochs=2,
        out=str(tmp_path),
        progress=False,
        tensorboard=False,
        rollout="independent",
    )
    base.update(kw)
    return Args(**base)


def _run(tmp_path, **kw):
    """A short run's log rows and final weights."""
    result = train(_args(tmp_path, **kw))
    ck = load_checkpoint(result.checkpoint)
    weights = {f"{part}.{k}": v for part in ("actor", "critic") for k, v in ck[part].items()}
    return [[row.get(k) for k in KEYS] for row in result.history], weights


def _same_weights(a, b) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize(
    "algo, net",
    [("drl", {}), ("dtppo", {}), ("dtppo", {"net": "set", "d_model": 16, "layers": 1})],
    ids=["drl", "dtppo", "dtppo-set"],
)
def test_any_number_of_workers_trains_the_same_weights(tmp_path, algo, net):
    """Env i samples from its own stream and the actor sees one observation at a time, so
    who runs env i does not matter: in this process, 1 worker, 2 workers."""
    rows0, weights0 = _run(tmp_path / "w0", algo=algo, seed=2, **net)
    assert len(rows0) == 2  # 384 steps of 3 envs x 64
    for workers in (1, 2):
        rows, weights = _run(tmp_path / f"w{workers}", algo=algo, seed=2, workers=workers, **net)
        assert rows == rows0, workers
        assert _same_weights(weights, weights0), workers


def test_same_seed_same_weights_another_seed_others(tmp_path):
    rows_a, a = _run(tmp_path / "a", seed=3, workers=2, reward_norm=True)
    rows_b, b = _run(tmp_path / "b", seed=3, workers=2, reward_norm=True)
    rows_c, c = _run(tmp_path / "c", seed=4, workers=2, reward_norm=True)
    assert rows_a == rows_b and _same_weights(a, b)
    assert rows_a != rows_c and not _same_weights(a, c)


def test_independent_rollouts_differ_from_lock_step(tmp_path):
    """The opt-in mode samples from other streams: the shipped checkpoints' lock-step runs
    are not these."""
    rows_ind, _ = _run(tmp_path / "ind", seed=2)
    rows_lock, _ = _run(tmp_path / "lock", seed=2, rollout="lockstep")
    assert rows_ind != rows_lock


def _pool(workers: int) -> tuple[RolloutPool, ActorCritic]:
    args = _args("unused", num_envs=2)
    specs = env_specs(args, "physical", "cost", 2)
    pool = RolloutPool({"phys": specs}, {"phys": [0, 1]}, args, workers)
    torch.manual_seed(0)
    model = ActorCritic(observation_layout(pool.scenario), pool.n_actions, args.hidden)
    return pool, model


def test_pool_rollouts_match_in_process_ones():
    local, model = _pool(0)
    remote, _ = _pool(2)
    try:
        for _ in range(2):  # the second collect sends weights only
            pairs = zip(
                local.collect("phys", model, 32), remote.collect("phys", model, 32), strict=True
            )
            for a, b in pairs:
                for name in ("obs", "actions", "logprobs", "values", "rewards", "masks"):
                    assert np.array_equal(getattr(a, name), getattr(b, name)), name
    finally:
        remote.close()


def test_a_worker_that_dies_is_an_error_not_a_hang():
    pool, model = _pool(2)
    try:
        pool.collect("phys", model, 4)
        os.kill(pool.worker_pids[1], signal.SIGKILL)
        with pytest.raises(
            WorkerError, match=r"rollout worker 1 \(pid \d+\) died with exit code -9"
        ):
            pool.collect("phys", model, 4)
    finally:
        pool.close()


def test_a_worker_that_raises_is_an_error_with_its_traceback():
    pool, model = _pool(2)
    try:
        pool.collect("phys", model, 4)
        other = ActorCritic(observation_layout(pool.scenario), pool.n_actions, 8)
        with pytest.raises(WorkerError, match="(?s)rollout worker 0 .* raised.*size mismatch"):
            pool.collect("phys", other, 4)
    finally:
        pool.close()


def test_numpy_slot_actor_is_the_torch_one():
    """The rollouts' numpy forward of the slot actor gives the module's logits (to float32
    rounding), on trained-looking (perturbed) weights."""
    _, model = _pool(0)
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.actor.parameters():
            p += 0.3 * torch.randn(p.shape, generator=gen)
        obs = torch.rand(16, model.obs_dim, generator=gen) * 2 - 1
        want = model.actor(obs).numpy()
    fast = SlotScorerNumpy(model.actor)
    got = np.stack([fast(row) for row in obs.numpy()])
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
