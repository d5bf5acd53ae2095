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
from dataclasses import dataclass, field
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import torch
from torch import nn

from agents.checkpoints import save_checkpoint
from agents.env import observation_layout
from agents.networks import SlotScorer
from agents.ppo import TrainResult, _append_csv, env_specs, episode_means
from agents.vec import LocalEnvs

__all__ = ["Args", "ReplayBuffer", "td_targets", "train"]


@dataclass
class Args:
    """One DQN / DDQN training run."""

    scenario: str = "gas_station"
    algo: str = "ddqn"  # dqn | ddqn
    total_steps: int = 60_000
    seed: int = 0
    num_envs: int = 4
    horizon_slots: int | None = None
    rate: float | None = None  # routine task rate chi to train at (default: the scenario's)
    robots: int | None = None  # fleet size to train with (default: the scenario's)
    overrides: dict[str, Any] = field(default_factory=dict)  # dotted scenario fields
    reward: str = "cost"
    work_conserving: bool = True  # no "wait" while a task is valid (agents.env)
    charge_below_frac: float | None = 0.8  # nor "charge" at this battery fraction or more
    gamma: float = 0.999  # per slot of simulated time
    lr: float = 3e-4
    buffer_size: int = 50_000
    batch_size: int = 256
    learning_starts: int = 2_000
    train_every: int = 4  # env steps per gradient step
    target_every: int = 1_000  # env steps between target-network copies
    eps_start: float = 1.0
    eps_end: float = 0.05
    eps_fraction: float = 0.3  # of total_steps over which epsilon decays linearly
    hidden: int = 64
    max_grad_norm: float = 10.0
    out: str = "runs/ddqn"
    device: str = "cpu"
    resume: str | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        if self.algo not in ("dqn", "ddqn"):
            raise ValueError(f"algo: '{self.algo}' is not one of dqn, ddqn")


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
        j = self.i
        self.obs[j], self.actions[j], self.rewards[j] = obs, action, reward
        self.discounts[j], self.dones[j] = discount, done
        self.next_obs[j], self.next_masks[j] = next_obs, next_mask
        self.i = (j + 1) % self.size
        self.n = min(self.n + 1, self.size)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, torch.Tensor]:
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
    """Train a DQN / DDQN allocator; checkpoints and a CSV log under ``args.out``."""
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
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "log.csv"
    history, losses = [], []
    t0, step = time.perf_counter(), 0
    while step < args.total_steps:
        masks = np.stack([env.action_masks() for env in envs])
        eps = _epsilon(args, step)
        with torch.no_grad():
            _, greedy = masked_max(q_net(torch.as_tensor(obs)), torch.as_tensor(masks))
        for i, env in enumerate(envs):
            valid = np.flatnonzero(masks[i])
            action = int(rng.choice(valid)) if rng.random() < eps else int(greedy[i])
            before = env.sim.env.now
            next_obs, reward, _, truncated, info = env.step(action)
            discount = args.gamma ** ((env.sim.env.now - before) / slot_s)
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
            if step % 2048 == 0:
                row = _row(step, time.perf_counter() - t0, eps, losses, episodes)
                history.append(row)
                _append_csv(log_path, row)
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


def _row(
    step: int, seconds: float, eps: float, losses: list[float], episodes: list[dict]
) -> dict[str, float]:
    row = {
        "iteration": float(step),
        "global_step": float(step),
        "seconds": seconds,
        "reward_mean": float("nan"),
        "v_loss": float(np.mean(losses[-200:])) if losses else float("nan"),
        "entropy": eps,
    }
    row.update(episode_means(episodes))
    return row
