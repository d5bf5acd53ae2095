"""Warm start of the set-based DTPPO actor by imitation of a teacher that looks ahead in the twin.

``python -m agents.imitation --scenario gas_station_heavy --out runs/imitation`` collects
decisions of the teacher on scenario variants drawn per episode (:mod:`agents.variants`: task
rate, service times and fleet size across the heavy range, some episodes at light load),
trains the set network's actor (:class:`agents.set_net.SetScorer`) to pick the teacher's
action by masked cross-entropy, and writes a checkpoint that ``python -m agents.train --init``
fine-tunes with PPO (:mod:`agents.ppo`).

Data collection is DAgger (Ross, Gordon, Bagnell 2011): round 0 follows the teacher; in round
``i`` > 0 each decision is taken by the teacher with probability ``beta ** i`` and by the
current student otherwise, and every visited decision is labelled with the teacher's action,
so the student also learns what to do in the states its own mistakes lead to. The data of all
rounds is kept and the student is retrained on it after each round.

The default teacher is :class:`agents.lookahead.LookaheadPolicy` over the ``nearest`` rule
(its top ``k`` actions scored by drift-plus-penalty rollouts in sampled twin forks): the
twin's look-ahead is what the student distils. A decision whose teacher action is outside the
student's mask (a teacher that waits beside valid work) is followed but not learnt from
(``skipped`` in the log). Episodes are collected in ``workers`` processes; every episode's
seed, variant and (per round) student weights are fixed, so the data set does not depend on
the number of workers.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import torch

from agents.actor_critic import ActorCritic, checkpoint_dict, masked_logits
from agents.callbacks import (
    Callback,
    CallbackList,
    CsvLog,
    Iteration,
    ProgressLines,
    SaveCheckpoint,
)
from agents.checkpoints import load_checkpoint
from agents.env import StationEnv
from agents.options import UsageError, add_flags, check_fields, option, parse_into
from agents.pool import TaskPool
from agents.set_obs import MAX_ROBOTS, SetLayout
from agents.variants import HEAVY_RANGE
from desim.errors import PolicyError, ScenarioError
from desim.policy import Policy, make_policy
from desim.scenario import Scenario, load_scenario

__all__ = ["ImitationArgs", "ImitationResult", "collect_episode", "fit", "train_imitation"]


@dataclass
class ImitationArgs:
    """One imitation run (DAgger over the teacher; see the module docstring). Each field's
    help and range are in its metadata (:func:`agents.options.option`): the checks of
    ``__post_init__`` and the flags of ``python -m agents.imitation`` come from them."""

    scenario: str = option("gas_station_heavy", "scenario: built-in name or TOML path")
    teacher: str = option("lookahead", 'a registered policy, or "lookahead" over teacher_base')
    teacher_base: str = option("nearest", "the look-ahead teacher's base policy")
    teacher_k: int = option(2, "look-ahead: top actions of the base scored", low=1)
    teacher_horizon_s: float = option(600.0, "look-ahead: horizon of each future (s)", low=0.0)
    teacher_samples: int = option(3, "look-ahead: sampled futures per action", low=1)
    episodes: int = option(8, "episodes per round", low=1)
    rounds: int = option(3, "DAgger rounds (round 0: the teacher acts)", low=1)
    beta: float = option(
        0.5, "round i: the teacher acts with probability beta ** i", low=0.0, high=1.0
    )
    horizon_slots: int | None = option(
        200, "episode length T of the collection (none: the scenario's)"
    )
    randomise: bool = option(True, "per-episode variants (agents.variants.HEAVY_RANGE)")
    seed: int = option(1, "seed of the episodes and the fit", low=0)
    max_robots: int = option(MAX_ROBOTS, "set net: robot rows of the observation", low=1)
    d_model: int = option(32, "set net: token width", low=4, multiple_of=4)
    layers: int = option(2, "set net: encoder layers", low=1, high=16)
    hidden: int = option(64, "kept in the checkpoint for the PPO critic's record", low=1)
    epochs: int = option(8, "passes over the data after each round", low=1)
    lr: float = option(1e-3, "learning rate (Adam)", low=0.0)
    batch_size: int = option(256, "samples per gradient step", low=1)
    workers: int = option(2, "processes collecting episodes (0 or 1: in this process)", low=0)
    init: str = option(
        "", "start the student from this checkpoint's actor (rounds from 1)", metavar="CHECKPOINT"
    )
    algo: str = option("dtppo", "recorded: the PPO variant the warm start is for")
    out: str = option("runs/imitation", "output folder", metavar="DIR")

    def __post_init__(self) -> None:
        check_fields(self)


@dataclass
class ImitationResult:
    checkpoint: str
    samples: int
    seconds: float
    history: list[dict[str, float]]


def _teacher(args: ImitationArgs, scenario: Scenario) -> Policy:
    if args.teacher == "lookahead":
        from agents.lookahead import LookaheadPolicy

        return LookaheadPolicy(
            scenario,
            base=args.teacher_base,
            k=args.teacher_k,
            horizon_s=args.teacher_horizon_s,
            samples=args.teacher_samples,
        )
    return make_policy(args.teacher, scenario)


def _env(args: ImitationArgs) -> StationEnv:
    return StationEnv(
        load_scenario(args.scenario),
        plant="physical",
        reward="lyapunov",
        horizon_slots=args.horizon_slots,
        obs="set",
        max_robots=args.max_robots,
        randomise=HEAVY_RANGE if args.randomise else None,
    )


def collect_episode(
    args: ImitationArgs, seed: int, beta: float, actor_state: dict | None
) -> dict[str, Any]:
    """One episode: (obs, mask, teacher action) of every decision, and its metrics."""
    torch.set_num_threads(1)
    env = _env(args)
    obs, info = env.reset(seed=seed)
    scenario = env.scenario  # this episode's variant
    teacher = _teacher(args, scenario)
    teacher.reset(seed)
    student = None
    if actor_state is not None and beta < 1.0:
        model = ActorCritic(
            SetLayout(args.max_robots, scenario.tasks.candidates),
            scenario.tasks.candidates + 2,
            args.hidden,
            args.d_model,
            args.layers,
        )
        model.actor.load_state_dict(actor_state)
        student = model.actor.eval()
    coin = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(8,)))
    xs, ms, ys = [], [], []
    skipped = agreed = 0
    truncated = env.decision is None
    while not truncated:
        assert env.decision is not None  # a running episode has a pending decision
        mask = info["action_mask"]
        label = int(teacher.act(env.decision))
        action = label
        if student is not None and coin.random() >= beta:
            with torch.no_grad():
                logits = student(torch.as_tensor(obs).unsqueeze(0))[0].numpy()
            action = int(np.argmax(np.where(mask, logits, -np.inf)))
        if mask[label]:
            xs.append(obs)
            ms.append(mask)
            ys.append(label)
            agreed += int(action == label)
        else:
            skipped += 1
        obs, _r, _term, truncated, info = env.step(action)
    metrics = env.metrics()
    return {
        "obs": np.asarray(xs, dtype=np.float32).reshape(len(xs), -1),
        "masks": np.asarray(ms, dtype=bool).reshape(len(ms), -1),
        "labels": np.asarray(ys, dtype=np.int64),
        "skipped": skipped,
        "agreed": agreed,
        "completion_pct": metrics.completion_pct,
        "robots": scenario.robots.count,
        "rate": scenario.tasks.routine_rate_per_min,
    }


def fit(
    actor: torch.nn.Module,
    obs: np.ndarray,
    masks: np.ndarray,
    labels: np.ndarray,
    epochs: int,
    lr: float,
    batch_size: int,
    seed: int,
) -> list[float]:
    """Masked cross-entropy of ``actor`` on a fixed data set; the mean loss of every epoch."""
    rng = np.random.default_rng(seed)
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    x, m, y = torch.as_tensor(obs), torch.as_tensor(masks), torch.as_tensor(labels)
    losses = []
    actor.train()
    for _ in range(epochs):
        order = rng.permutation(len(y))
        total = 0.0
        for start in range(0, len(y), batch_size):
            idx = torch.as_tensor(order[start : start + batch_size])
            logits = masked_logits(actor(x[idx]), m[idx])
            loss = torch.nn.functional.cross_entropy(logits, y[idx])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(actor.parameters(), 1.0)
            opt.step()
            total += float(loss.detach()) * len(idx)
        losses.append(total / max(len(y), 1))
    actor.eval()
    return losses


def _accuracy(actor: torch.nn.Module, obs, masks, labels) -> float:
    with torch.no_grad():
        logits = masked_logits(actor(torch.as_tensor(obs)), torch.as_tensor(masks))
    return float((logits.argmax(-1).numpy() == labels).mean()) if len(labels) else float("nan")


def train_imitation(args: ImitationArgs, progress: bool = True) -> ImitationResult:
    """DAgger rounds of collection and fitting; writes ``policy.pt`` and ``log.csv``."""
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    base = load_scenario(args.scenario)
    n_slots = base.tasks.candidates
    model = ActorCritic(
        SetLayout(args.max_robots, n_slots), n_slots + 2, args.hidden, args.d_model, args.layers
    )
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    first = 0
    if args.init:
        ck = load_checkpoint(args.init, obs_dim=model.obs_dim, n_actions=model.n_actions)
        model.actor.load_state_dict(ck["actor"])
        first = 1  # the student already knows something: let it act from the first round
    data: dict[str, list[np.ndarray]] = {"obs": [], "masks": [], "labels": []}
    history: list[dict[str, float]] = []
    callbacks = CallbackList(_callbacks(args, out, model, progress))
    t0 = time.perf_counter()
    for rnd in range(first, first + args.rounds):
        beta = args.beta**rnd
        seeds = [args.seed * 100_000 + rnd * 1_000 + e for e in range(args.episodes)]
        state = None if beta >= 1.0 else {k: v.clone() for k, v in model.actor.state_dict().items()}
        jobs = [(args, s, beta, state) for s in seeds]
        if args.workers > 1:
            with TaskPool("imitation", collect_episode, args.workers) as pool:
                episodes = pool.map(jobs)
        else:
            episodes = [collect_episode(*job) for job in jobs]
        for ep in episodes:
            for key in data:
                data[key].append(ep[key])
        obs = np.concatenate(data["obs"])
        masks = np.concatenate(data["masks"])
        labels = np.concatenate(data["labels"])
        losses = fit(
            model.actor, obs, masks, labels, args.epochs, args.lr, args.batch_size, args.seed + rnd
        )
        new = sum(len(ep["labels"]) for ep in episodes)
        row = {
            "round": float(rnd),
            "beta": beta,
            "samples": float(len(labels)),
            "new_samples": float(new),
            "skipped": float(sum(ep["skipped"] for ep in episodes)),
            # the student's agreement with the teacher on this round's own decisions (before
            # this round's fit; round 0 follows the teacher, so there it is 1)
            "agreement": sum(ep["agreed"] for ep in episodes) / max(new, 1),
            "episode_completion_pct": float(np.mean([ep["completion_pct"] for ep in episodes])),
            "loss_first": losses[0],
            "loss_last": losses[-1],
            "train_accuracy": _accuracy(model.actor, obs, masks, labels),
            "seconds": time.perf_counter() - t0,
        }
        history.append(row)
        callbacks.on_iteration(Iteration(rnd, len(labels), row))
        callbacks.on_checkpoint(Iteration(rnd, len(labels), row))
    callbacks.on_end(Iteration(first + args.rounds - 1, len(labels), last=True))
    final = out / "policy.pt"  # written after every round: the last round's student
    return ImitationResult(str(final), int(len(labels)), time.perf_counter() - t0, history)


def _callbacks(
    args: ImitationArgs, out: FsPath, model: ActorCritic, progress: bool
) -> list[Callback]:
    """An imitation run's callbacks: log.csv (a row per round), the student's checkpoint after
    every round, and a line per round when ``progress``."""
    callbacks: list[Callback] = [
        CsvLog(out / "log.csv"),
        SaveCheckpoint(
            out / "policy.pt", lambda _: {**checkpoint_dict(model, args, 0, 0), "imitation": True}
        ),
    ]
    if progress:
        callbacks.append(ProgressLines(_round_line))
    return callbacks


def _round_line(row: Mapping[str, Any]) -> str:
    return (
        f"round {int(row['round'])}: {int(row['samples'])} samples, "
        f"loss {row['loss_first']:.3f} -> {row['loss_last']:.3f}, "
        f"accuracy {row['train_accuracy']:.3f}, "
        f"episodes {row['episode_completion_pct']:.1f} %, {row['seconds']:.0f} s"
    )


def parse_args(argv: Sequence[str]) -> ImitationArgs:
    """The ``ImitationArgs`` of ``python -m agents.imitation ARGV`` (a flag per field; those
    not given keep the defaults); raises :class:`agents.options.UsageError` naming the flag."""
    from desim.cli import CommandParser

    p = CommandParser(
        prog="python -m agents.imitation",
        usage="%(prog)s [FLAG ...]",
        description="Warm-start the set-based DTPPO actor by DAgger imitation of a teacher.",
    )
    add_flags(p, ImitationArgs)
    return parse_into(p, ImitationArgs, argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: the process's); the exit status."""
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        result = train_imitation(args)
    except (UsageError, ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"checkpoint {result.checkpoint}")
    print(f"samples {result.samples} in {result.seconds:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
