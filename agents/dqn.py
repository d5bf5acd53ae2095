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
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.callbacks import (
    EPISODE_METRICS,
    Callback,
    CallbackList,
    CsvLog,
    Iteration,
    ProgressBar,
    SaveCheckpoint,
    episode_means,
)
from agents.env import observation_layout
from agents.networks import SlotScorer
from agents.options import check_fields, option
from agents.ppo import TrainResult
from agents.run_args import default_out, run_env_specs, shared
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


def train(args: Args, callbacks: Sequence[Callback] = ()) -> TrainResult:
    """Train a DQN / DDQN allocator on ``args.resolved()``; the checkpoint and a CSV log
    (:data:`LOG_COLUMNS`, a row every 2048 steps) under its ``out`` (:mod:`agents.callbacks`;
    ``callbacks`` are called after those)."""
    args = args.resolved()  # the checkpoint records the run as it trained
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    run = _Run(args, np.random.default_rng(args.seed))
    assert args.out is not None  # resolved above
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cbs = CallbackList([*_callbacks(args, out, run), *callbacks])
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()
    while run.step < args.total_steps:
        for eps in run.sweep():  # after each env step
            if run.step % LOG_EVERY == 0:
                row = _row(
                    run.step, time.perf_counter() - t0, eps, run.losses, run.rewards, run.episodes
                )
                history.append(row)
                cbs.on_iteration(Iteration(run.step, run.step, row))
                run.rewards.clear()
    cbs.on_end(Iteration(run.step, run.step, last=True))
    final = out / "policy.pt"
    return TrainResult(
        str(final), run.step, run.step, time.perf_counter() - t0, str(out / "log.csv"), history
    )


def _callbacks(args: Args, out: FsPath, run: _Run) -> list[Callback]:
    """A DQN run's own callbacks: log.csv, the progress bar of the steps, the final policy."""
    callbacks: list[Callback] = [CsvLog(out / "log.csv", LOG_COLUMNS)]
    if args.progress:
        callbacks.append(ProgressBar(args.planned_steps, desc="steps", unit="step", count="step"))
    callbacks.append(SaveCheckpoint(out / "policy.pt", run.checkpoint, at_end=True))
    return callbacks


class _Run:
    """A DQN run's state: the envs in turn, the online and target networks, the optimiser,
    the replay buffer, the steps taken and what the log rows average."""

    def __init__(self, args: Args, rng: np.random.Generator):
        self.args, self.rng = args, rng
        self.envs = LocalEnvs(run_env_specs(args, "physical", args.reward, args.num_envs)).envs
        first = self.envs[0]
        self.layout = observation_layout(first.scenario)
        self.n_actions = int(first.action_space.n)
        self.q_net = SlotScorer(self.layout, args.hidden, 1.0)
        self.target = SlotScorer(self.layout, args.hidden, 1.0)
        self.target.load_state_dict(self.q_net.state_dict())
        self.optimizer = torch.optim.Adam(self.q_net.parameters(), lr=args.lr)
        self.buffer = ReplayBuffer(args.buffer_size, self.layout.size, self.n_actions)
        self.slot_s = first.scenario.horizon.slot_s
        self.seeds = [args.seed * 1000 + i for i in range(args.num_envs)]
        self.obs = np.stack(
            [env.reset(seed=s)[0] for env, s in zip(self.envs, self.seeds, strict=True)]
        )
        self.episodes: list[dict] = []
        self.losses: list[float] = []
        self.rewards: list[float] = []
        self.step = 0

    def sweep(self) -> Iterator[float]:
        """One step of every env in turn (epsilon-greedy on the online network, each
        transition stored, a gradient step and a target copy when due); yields the epsilon
        after each env's step."""
        args = self.args
        masks = np.stack([env.action_masks() for env in self.envs])
        eps = _epsilon(args, self.step)
        with torch.no_grad():
            _, greedy = masked_max(self.q_net(torch.as_tensor(self.obs)), torch.as_tensor(masks))
        for i in range(len(self.envs)):
            valid = np.flatnonzero(masks[i])
            action = int(self.rng.choice(valid)) if self.rng.random() < eps else int(greedy[i])
            self._env_step(i, action)
            self.step += 1
            if self.step >= args.learning_starts and self.step % args.train_every == 0:
                self.losses.append(
                    _gradient_step(
                        self.q_net, self.target, self.optimizer, self.buffer, args, self.rng
                    )
                )
            if self.step % args.target_every == 0:
                self.target.load_state_dict(self.q_net.state_dict())
            yield eps

    def _env_step(self, i: int, action: int) -> None:
        env = self.envs[i]
        before = env.now
        next_obs, reward, _, truncated, info = env.step(action)
        discount = self.args.gamma ** ((env.now - before) / self.slot_s)
        self.rewards.append(float(reward))
        self.buffer.add(
            self.obs[i], action, reward, discount, float(truncated), next_obs, info["action_mask"]
        )
        if truncated:
            self.episodes.append(info["metrics"])
            self.seeds[i] += 10_007
            next_obs, _ = env.reset(seed=self.seeds[i])
        self.obs[i] = next_obs

    def checkpoint(self, it: Iteration) -> dict[str, Any]:
        """The checkpoint of the online network at ``it``."""
        return {
            "algo": self.args.algo,
            "obs_dim": self.layout.size,
            "n_actions": self.n_actions,
            "hidden": self.args.hidden,
            "layout": self.layout.as_list(),
            "net": "slot",
            "q": self.q_net.state_dict(),
            "args": json.dumps(dataclasses.asdict(self.args)),
            "global_step": it.step,
            "iteration": it.step,
            "scenario": self.args.scenario,
        }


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
