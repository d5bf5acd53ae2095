"""DQN and Double DQN on the same environment as DTPPO (the paper's value-based baselines).

Reads top to bottom: :class:`Args`, the TD targets, the replay buffer, then :func:`train`.
The Q-network is the slot scorer of :mod:`agents.networks` (one shared scorer per candidate
slot, plus charge and wait); the greedy action is taken over valid actions only, and so is the
max (DQN) or argmax (Double DQN) of the target. The reward is the cost reward (``-V C / R``) by
default, as for the paper's DRL baselines; steps are discounted by the simulated time they
span, like the PPO trainer (gamma per slot).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.checkpoints import save_checkpoint
from agents.env import observation_layout
from agents.networks import SlotScorer
from agents.options import check_fields, option
from agents.ppo import (
    EPISODE_METRICS,
    TrainResult,
    append_log,
    default_out,
    env_specs,
    episode_means,
    progress_bar,
    shared,
)
from agents.vec import LocalEnvs

__all__ = ["LOG_COLUMNS", "Args", "ReplayBuffer", "td_targets", "train"]


@dataclass
class Args:
    """One DQN / DDQN training run. Each field's help, range and choices are in its metadata
    (:func:`agents.options.option`): the checks of ``__post_init__`` and the flags of
    ``python -m agents.train`` come from them; :meth:`resolved` fills in the output folder."""

    scenario: str = shared("scenario")
    algo: str = option("ddqn", "DQN or Double DQN", choices=("dqn", "ddqn"))
    total_steps: int = option(
        60_000,
        "physical environment steps (decisions), rounded up to a multiple of num_envs",
        low=1,
    )
    seed: int = shared("seed")
    num_envs: int = option(4, "physical environments stepped in turn", low=1)
    horizon_slots: int | None = shared("horizon_slots")
    rate: float | None = shared("rate")
    robots: int | None = shared("robots")
    overrides: dict[str, Any] = shared("overrides")
    reward: str = option("cost", "reward (agents.env)", choices=("cost", "lyapunov"))
    work_conserving: bool = shared("work_conserving")
    charge_below_frac: float | None = shared("charge_below_frac")
    gamma: float = option(0.999, "discount per slot of simulated time", low=0.0, high=1.0)
    lr: float = option(3e-4, "learning rate (Adam)", low=0.0)
    buffer_size: int = option(50_000, "replay buffer transitions", low=1)
    batch_size: int = option(256, "transitions per gradient step", low=1)
    learning_starts: int = option(2_000, "env steps before the first gradient step", low=0)
    train_every: int = option(4, "env steps per gradient step", low=1)
    target_every: int = option(1_000, "env steps between target-network copies", low=1)
    eps_start: float = option(1.0, "exploration epsilon at the start", low=0.0, high=1.0)
    eps_end: float = option(0.05, "exploration epsilon at the end", low=0.0, high=1.0)
    eps_fraction: float = option(
        0.3, "fraction of total_steps over which epsilon decays linearly", low=0.0, high=1.0
    )
    hidden: int = option(64, "slot net: hidden width", low=1)
    max_grad_norm: float = option(10.0, "gradient-norm clip", low=0.0)
    out: str | None = shared("out")
    progress: bool = option(True, "a progress bar of the steps")

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def planned_steps(self) -> int:
        """Environment steps the run trains: the envs step in turn, so total_steps is rounded
        up to a multiple of num_envs."""
        return -(-self.total_steps // self.num_envs) * self.num_envs

    def rounding(self) -> str:
        """How total_steps is rounded to the steps trained, in words."""
        return (
            f"the {self.num_envs} envs step in turn, so total_steps is rounded up to a multiple "
            f"of {self.num_envs}"
        )

    def resolved(self) -> Args:
        """The run as it trains, a new ``Args``: ``out`` defaults to
        ``runs/<algo>-<scenario>-s<seed>``."""
        return dataclasses.replace(
            self, out=self.out if self.out is not None else default_out(self)
        )


def masked_max(q: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(max, argmax) of q over the valid actions of each row."""
    q = torch.where(mask, q, torch.full_like(q, -torch.inf))
    return q.max(dim=-1)


def td_targets(
    reward: torch.Tensor,
    discount: torch.Tensor,
    done: torch.Tensor,
    next_q_online: torch.Tensor,
    next_q_target: torch.Tensor,
    next_mask: torch.Tensor,
    double: bool,
) -> torch.Tensor:
    """r + discount * (1 - done) * Q_target(s', a*), a* = argmax_valid Q_target (DQN) or
    argmax_valid Q_online (Double DQN)."""
    if double:
        _, best = masked_max(next_q_online, next_mask)
        value = next_q_target.gather(-1, best.unsqueeze(-1)).squeeze(-1)
    else:
        value, _ = masked_max(next_q_target, next_mask)
    return reward + discount * (1.0 - done) * value


class ReplayBuffer:
    """A ring buffer of (obs, action, reward, discount, done, next_obs, next_mask)."""

    def __init__(self, size: int, obs_dim: int, n_actions: int):
        self.size, self.n, self.i = size, 0, 0
        self.obs = np.zeros((size, obs_dim), np.float32)
        self.next_obs = np.zeros((size, obs_dim), np.float32)
        self.actions = np.zeros(size, np.int64)
        self.rewards = np.zeros(size, np.float32)
        self.discounts = np.zeros(size, np.float32)
        self.dones = np.zeros(size, np.float32)
        self.next_masks = np.zeros((size, n_actions), bool)

    def add(self, obs, action, reward, discount, done, next_obs, next_mask) -> None:
        """Store one transition, overwriting the oldest once the buffer is full."""
        j = self.i
        self.obs[j], self.actions[j], self.rewards[j] = obs, action, reward
        self.discounts[j], self.dones[j] = discount, done
        self.next_obs[j], self.next_masks[j] = next_obs, next_mask
        self.i = (j + 1) % self.size
        self.n = min(self.n + 1, self.size)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """``batch`` stored transitions drawn uniformly with ``rng``, as tensors."""
        idx = rng.integers(0, self.n, size=batch)
        return {
            "obs": torch.as_tensor(self.obs[idx]),
            "actions": torch.as_tensor(self.actions[idx]),
            "rewards": torch.as_tensor(self.rewards[idx]),
            "discounts": torch.as_tensor(self.discounts[idx]),
            "dones": torch.as_tensor(self.dones[idx]),
            "next_obs": torch.as_tensor(self.next_obs[idx]),
            "next_masks": torch.as_tensor(self.next_masks[idx]),
        }


def _epsilon(args: Args, step: int) -> float:
    frac = min(1.0, step / max(1.0, args.eps_fraction * args.total_steps))
    return args.eps_start + frac * (args.eps_end - args.eps_start)


def train(args: Args) -> TrainResult:
    """Train a DQN / DDQN allocator on ``args.resolved()``; the checkpoint and a CSV log
    (:data:`LOG_COLUMNS`, a row every 2048 steps) under its ``out``."""
    args = args.resolved()  # the checkpoint records the run as it trained
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    rng = np.random.default_rng(args.seed)
    envs = LocalEnvs(env_specs(args, "physical", args.reward, args.num_envs)).envs
    first = envs[0]
    layout = observation_layout(first.scenario)
    n_actions = int(first.action_space.n)
    q_net, target = SlotScorer(layout, args.hidden, 1.0), SlotScorer(layout, args.hidden, 1.0)
    target.load_state_dict(q_net.state_dict())
    optimizer = torch.optim.Adam(q_net.parameters(), lr=args.lr)
    buffer = ReplayBuffer(args.buffer_size, layout.size, n_actions)
    slot_s = first.scenario.horizon.slot_s
    seeds = [args.seed * 1000 + i for i in range(args.num_envs)]
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)])
    episodes: list[dict] = []
    assert args.out is not None  # resolved above
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "log.csv"
    history, losses, rewards = [], [], []
    bar = progress_bar(args.planned_steps, args.progress, desc="steps", unit="step")
    t0, step = time.perf_counter(), 0
    while step < args.total_steps:
        masks = np.stack([env.action_masks() for env in envs])
        eps = _epsilon(args, step)
        with torch.no_grad():
            _, greedy = masked_max(q_net(torch.as_tensor(obs)), torch.as_tensor(masks))
        for i, env in enumerate(envs):
            valid = np.flatnonzero(masks[i])
            action = int(rng.choice(valid)) if rng.random() < eps else int(greedy[i])
            before = env.now
            next_obs, reward, _, truncated, info = env.step(action)
            discount = args.gamma ** ((env.now - before) / slot_s)
            rewards.append(float(reward))
            buffer.add(
                obs[i], action, reward, discount, float(truncated), next_obs, info["action_mask"]
            )
            if truncated:
                episodes.append(info["metrics"])
                seeds[i] += 10_007
                next_obs, _ = env.reset(seed=seeds[i])
            obs[i] = next_obs
            step += 1
            if step >= args.learning_starts and step % args.train_every == 0:
                losses.append(_gradient_step(q_net, target, optimizer, buffer, args, rng))
            if step % args.target_every == 0:
                target.load_state_dict(q_net.state_dict())
            if step % LOG_EVERY == 0:
                row = _row(step, time.perf_counter() - t0, eps, losses, rewards, episodes)
                history.append(row)
                append_log(log_path, row, LOG_COLUMNS)
                rewards.clear()
                if bar is not None:
                    bar.update(LOG_EVERY)
    if bar is not None:
        bar.update(step - bar.n)
        bar.close()
    final = out / "policy.pt"
    save_checkpoint(
        final,
        {
            "algo": args.algo,
            "obs_dim": layout.size,
            "n_actions": n_actions,
            "hidden": args.hidden,
            "layout": layout.as_list(),
            "net": "slot",
            "q": q_net.state_dict(),
            "args": json.dumps(dataclasses.asdict(args)),
            "global_step": step,
            "iteration": step,
            "scenario": args.scenario,
        },
    )
    return TrainResult(str(final), step, step, time.perf_counter() - t0, str(log_path), history)


def _gradient_step(
    q_net: nn.Module,
    target: nn.Module,
    optimizer,
    buffer: ReplayBuffer,
    args: Args,
    rng: np.random.Generator,
) -> float:
    b = buffer.sample(args.batch_size, rng)
    with torch.no_grad():
        next_target = target(b["next_obs"])
        next_online = q_net(b["next_obs"]) if args.algo == "ddqn" else next_target
        y = td_targets(
            b["rewards"],
            b["discounts"],
            b["dones"],
            next_online,
            next_target,
            b["next_masks"],
            double=args.algo == "ddqn",
        )
    q = q_net(b["obs"]).gather(-1, b["actions"].unsqueeze(-1)).squeeze(-1)
    loss = nn.functional.smooth_l1_loss(q, y)
    optimizer.zero_grad()
    loss.backward()
    nn.utils.clip_grad_norm_(q_net.parameters(), args.max_grad_norm)
    optimizer.step()
    return float(loss.detach())


LOG_EVERY = 2048  # env steps between rows of log.csv
#: the columns of a DQN run's log.csv: ``td_loss`` the mean Huber TD loss of the last 200
#: gradient steps, ``epsilon`` the exploration rate, ``reward_mean`` over the row's steps
LOG_COLUMNS = (
    "iteration",
    "global_step",
    "seconds",
    "reward_mean",
    "td_loss",
    "epsilon",
    *EPISODE_METRICS,
)


def _row(
    step: int,
    seconds: float,
    eps: float,
    losses: list[float],
    rewards: list[float],
    episodes: list[dict],
) -> dict[str, float]:
    row = {
        "iteration": float(step),
        "global_step": float(step),
        "seconds": seconds,
        "reward_mean": float(np.mean(rewards)) if rewards else float("nan"),
        "td_loss": float(np.mean(losses[-200:])) if losses else float("nan"),
        "epsilon": eps,
    }
    row.update(episode_means(episodes))
    return row
