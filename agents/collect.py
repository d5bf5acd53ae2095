"""PPO's rollouts: the (steps, envs) arrays, the running return scale, the lock-step collector.

:class:`Collector` steps a batch of environments (:mod:`agents.vec`) in lock step: one call of
the policy for all envs at every step, one seeded sampling stream; :class:`Rollout` is what it
collects and what :mod:`agents.rollout`'s independent collector fills the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from agents.vec import EnvBatch
from desim.scenario import Scenario

if TYPE_CHECKING:
    from agents.actor_critic import ActorCritic
    from agents.ppo import Args

__all__ = ["Collector", "ReturnScale", "Rollout", "sample_actions"]


@dataclass
class Rollout:
    """One collection: arrays over (steps, envs), then the advantages and returns of GAE."""

    obs: np.ndarray
    actions: np.ndarray
    logprobs: np.ndarray
    rewards: np.ndarray
    discounts: np.ndarray
    dones: np.ndarray
    values: np.ndarray
    masks: np.ndarray
    advantages: np.ndarray | None = None
    returns: np.ndarray | None = None

    def flat(self) -> dict[str, np.ndarray]:
        """The rollout's arrays with the step and env axes flattened into one."""
        if self.advantages is None or self.returns is None:
            raise RuntimeError("flat() before the advantages and returns are computed")
        n = self.obs.shape[0] * self.obs.shape[1]
        return {
            "obs": self.obs.reshape(n, -1),
            "actions": self.actions.reshape(n),
            "logprobs": self.logprobs.reshape(n),
            "masks": self.masks.reshape(n, -1),
            "advantages": self.advantages.reshape(n),
            "returns": self.returns.reshape(n),
        }


class ReturnScale:
    """Running standard deviation of the discounted return (SB3's VecNormalize reward): a
    reward is divided by it so that returns are of order one whatever the scenario's scale."""

    def __init__(self, n: int):
        self.ret = np.zeros(n)
        self.count, self.mean, self.var = 1e-4, 0.0, 1.0

    def __call__(self, rewards: np.ndarray, discounts: np.ndarray, dones: np.ndarray) -> np.ndarray:
        self.ret = self.ret * discounts + rewards
        batch_mean, batch_var, n = float(self.ret.mean()), float(self.ret.var()), self.ret.size
        delta, total = batch_mean - self.mean, self.count + n
        self.mean += delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var, self.count = m2 / total, total
        self.ret[dones.astype(bool)] = 0.0
        return rewards / np.sqrt(self.var + 1e-8)


class Collector:
    """Steps a batch of environments (:mod:`agents.vec`) in lock step with the current policy."""

    def __init__(
        self, envs: EnvBatch, seeds: list[int], args: Args, source: EnvBatch | None = None
    ):
        self.envs = envs
        self.source = source  # for twin collectors: physical envs to sync from
        self.seeds = list(seeds)
        self.gamma = args.gamma
        self.time_discount = args.time_discount
        self.bootstrap = args.bootstrap_truncation
        self.scale = ReturnScale(envs.n) if args.reward_norm else None
        self.slot_s = envs.scenario.horizon.slot_s
        self.episodes: list[dict[str, Any]] = []
        self.obs = np.stack(self._reset(list(range(envs.n))))
        self.done = np.zeros(envs.n, dtype=np.float32)

    @property
    def scenario(self) -> Scenario:
        """The scenario the envs run."""
        return self.envs.scenario

    @property
    def n_actions(self) -> int:
        """Actions of each decision."""
        return self.envs.n_actions

    def _reset(self, idx: list[int]) -> list[np.ndarray]:
        seeds = []
        for i in idx:
            seeds.append(self.seeds[i])
            self.seeds[i] += 10_007  # next episode of this env: a new, reproducible seed
        snaps = self.source.snapshots(idx) if self.source is not None else None
        return self.envs.reset(idx, seeds, snaps)

    def resync(self) -> None:
        """Twin collectors: restart every twin env from its physical env's current state."""
        self.obs = np.stack(self._reset(list(range(self.envs.n))))
        self.done[:] = 0.0

    def collect(
        self, model: ActorCritic, steps: int, rng: torch.Generator
    ) -> tuple[Rollout, np.ndarray, np.ndarray]:
        """``steps`` steps of every env with ``model``; the rollout, last values and dones."""
        n = self.envs.n
        shape = (steps, n)
        buf = Rollout(
            obs=np.zeros((*shape, self.obs.shape[1]), np.float32),
            actions=np.zeros(shape, np.int64),
            logprobs=np.zeros(shape, np.float32),
            rewards=np.zeros(shape, np.float32),
            discounts=np.full(shape, self.gamma, np.float32),
            dones=np.zeros(shape, np.float32),
            values=np.zeros(shape, np.float32),
            masks=np.zeros((*shape, self.envs.n_actions), bool),
        )
        for t in range(steps):
            masks = self.envs.masks()
            buf.obs[t], buf.dones[t], buf.masks[t] = self.obs, self.done, masks
            with torch.no_grad():
                obs_t = torch.as_tensor(self.obs)
                dist = model.dist(obs_t, torch.as_tensor(masks))
                action = sample_actions(dist, rng)
                buf.logprobs[t] = dist.log_prob(action).numpy()
                buf.values[t] = model.value(obs_t).numpy()
            buf.actions[t] = action.numpy()
            ended, final_obs = [], []
            for i, st in enumerate(self.envs.step(buf.actions[t])):
                buf.rewards[t, i] = st.reward
                if self.time_discount:  # gamma per slot of simulated time spanned
                    buf.discounts[t, i] = self.gamma ** (st.elapsed_s / self.slot_s)
                self.done[i] = float(st.truncated)
                self.obs[i] = st.obs
                if st.truncated:
                    assert st.metrics is not None  # an ended episode carries its metrics
                    self.episodes.append(st.metrics)
                    ended.append(i)
                    final_obs.append(st.obs)
            if self.scale is not None:
                buf.rewards[t] = self.scale(buf.rewards[t], buf.discounts[t], self.done)
            if ended and self.bootstrap:  # a truncation, not an end: V of where it stopped
                with torch.no_grad():
                    tail = model.value(torch.as_tensor(np.stack(final_obs))).numpy()
                buf.rewards[t, ended] += buf.discounts[t, ended] * tail
            if ended:  # episodes are independent: resetting after the others' steps is the same
                for i, obs in zip(ended, self._reset(ended), strict=True):
                    self.obs[i] = obs
        with torch.no_grad():
            last_value = model.value(torch.as_tensor(self.obs)).numpy()
        return buf, last_value, self.done.copy()


def sample_actions(dist: torch.distributions.Categorical, rng: torch.Generator) -> torch.Tensor:
    """Seeded categorical sampling by inverse CDF. Masked actions have probability exactly 0,
    so their intervals are empty and ``right=True`` never lands on one."""
    cdf = dist.probs.cumsum(-1)
    u = torch.rand(cdf.shape[0], 1, generator=rng) * cdf[:, -1:]
    return torch.searchsorted(cdf, u, right=True).squeeze(-1).clamp(max=cdf.shape[-1] - 1)
