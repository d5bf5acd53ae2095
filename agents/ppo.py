"""DTPPO: twin-assisted PPO with masked actions (MODEL.md section 10, CleanRL-readable).

Reads top to bottom: the :class:`Args` of a run, GAE, the update, then :func:`train` (the
network is :mod:`agents.actor_critic`, rollout collection :mod:`agents.collect`, what the run
reports :mod:`agents.callbacks`). Algorithm 1 made concrete::

    for iteration in 1..m:
        physical rollouts: num_steps decisions in each of num_envs physical plants
        twin rollouts: twin_ratio * num_steps decisions in twin plants, each reset from the
                       synced state (snapshot) of a physical plant, future arrivals sampled
        GAE advantages on both (gamma, lambda) with the critic V_psi
        for epoch in 1..update_epochs, minibatches of minibatch_size:
            actor: clipped surrogate on actor_data, entropy bonus ent_coef
            critic: value loss on critic_data, coefficient vf_coef; grad-norm clip

``algo`` picks the variant: ``dtppo`` (Lyapunov reward, twin-assisted: the paper's
Ly+DTPPO), ``dtppo-noly`` (cost reward, twin-assisted: the DTPPO ablation row) and ``drl``
(cost reward, physical plant only). The horizon ends an episode by *truncation* (the env never
terminates: the plant would run on), and, as in Stable-Baselines3, the trainer bootstraps
there: the last step's reward gets ``discount * V(last observation)`` added
(``bootstrap_truncation``, default on), so both trainers learn the same infinite-horizon
problem.

``net`` picks the network: ``slot`` (:mod:`agents.networks`, the slot observation) or ``set``
(:mod:`agents.set_net`, an attention encoder over every robot and candidate task with a
pointer output, the set observation of :mod:`agents.set_obs`). ``init`` starts from a
checkpoint's weights (the imitation warm start of :mod:`agents.imitation`), with the actor
frozen for ``critic_warmup`` iterations while the critic catches up; ``randomise`` draws the
task rate, service times and fleet size of every episode from
:data:`agents.variants.HEAVY_RANGE`; ``reward_norm`` divides rewards by a running standard
deviation of the discounted return (SB3's VecNormalize reward scaling). Actor and critic have
separate Adam optimisers (``lr_actor``, ``lr_critic``) and gradient-norm clips.

Decisions are events, not ticks: with ``time_discount`` (default) a step that spans dt seconds
is discounted by gamma ** (dt / Delta), gamma per slot. Discounting per decision instead lets
an agent push costs into the discounted future by deciding more often (waiting), and PPO
learns exactly that: we saw the completion rate collapse to under 50 % within 25k steps.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
import torch
from torch import nn

from agents.actor_critic import ActorCritic, checkpoint_dict
from agents.actor_critic import masked_logits as masked_logits  # for agents/generalist.py
from agents.callbacks import (
    EPISODE_METRICS,
    Callback,
    CallbackList,
    CsvLog,
    Iteration,
    ProgressBar,
    SaveCheckpoint,
    TensorBoard,
    episode_means,
)
from agents.checkpoints import load_checkpoint
from agents.collect import Collector, Rollout
from agents.env import observation_layout
from agents.networks import ObsLayout
from agents.options import check_fields, option
from agents.run_args import default_out, run_env_specs, shared
from agents.set_obs import MAX_ROBOTS, SetLayout
from agents.vec import EnvSpec, make_batch
from desim.scenario import Scenario

if TYPE_CHECKING:
    from agents.rollout import IndependentCollector

__all__ = ["ALGOS", "ActorCritic", "Args", "TrainResult", "compute_gae", "masked_logits", "train"]


class Variant(TypedDict):
    """A PPO variant: its reward and whether it trains on the twin."""

    reward: str
    twin: bool


ALGOS: dict[str, Variant] = {
    "dtppo": {"reward": "lyapunov", "twin": True},
    "dtppo-noly": {"reward": "cost", "twin": True},
    "drl": {"reward": "cost", "twin": False},
}


@dataclass
class Args:
    """One training run. Defaults: MODEL.md section 1 / the paper's Table 2. Each field's help,
    range and choices are in its metadata (:func:`agents.options.option`): the checks of
    ``__post_init__`` and the flags of ``python -m agents.train`` come from them. What the
    given fields imply (the output folder, drl's data, a warm start's network) is filled in by
    :meth:`resolved`, which leaves this object as it was given."""

    scenario: str = shared("scenario")
    algo: str = option("dtppo", "PPO variant (module docstring)", choices=ALGOS)
    total_steps: int = option(
        60_000,
        "physical environment steps (decisions), rounded down to whole iterations of "
        "num_envs x num_steps, at least one",
        low=1,
    )
    seed: int = shared("seed")
    num_envs: int = option(4, "physical environments stepped in lock step", low=1)
    num_steps: int = option(128, "steps per env and iteration", low=1)
    horizon_slots: int | None = shared("horizon_slots")
    rate: float | None = shared("rate")
    robots: int | None = shared("robots")
    overrides: dict[str, Any] = shared("overrides")
    gamma: float = option(
        0.999,
        "discount per slot of simulated time (per step without time_discount)",
        low=0.0,
        high=1.0,
    )
    time_discount: bool = option(True, "discount a step by the simulated time it spans")
    gae_lambda: float = option(0.95, "GAE lambda", low=0.0, high=1.0)
    lr_actor: float = option(3e-4, "actor learning rate (Adam)", low=0.0)
    lr_critic: float = option(3e-4, "critic learning rate (Adam)", low=0.0)
    update_epochs: int = option(10, "passes over each iteration's data", low=1)
    minibatch_size: int = option(256, "samples per gradient step", low=1)
    clip_coef: float = option(0.2, "PPO ratio clip", low=0.0)
    ent_coef: float = option(0.01, "entropy bonus coefficient", low=0.0)
    vf_coef: float = option(0.5, "value loss coefficient", low=0.0)
    max_grad_norm: float = option(0.5, "gradient-norm clip of actor and critic", low=0.0)
    hidden: int = option(64, "slot net and MLP critic: hidden width", low=1)
    work_conserving: bool = shared("work_conserving")
    charge_below_frac: float | None = shared("charge_below_frac")
    workers: int = option(0, "worker processes stepping the envs (0: in this process)", low=0)
    rollout: str = option(
        "lockstep",
        "lockstep: one policy call for all envs per step, one sampling stream (the shipped "
        "checkpoints'); independent: each env rolls out on its own with its own sampling "
        "stream, in each worker with a copy of the actor (agents.rollout; the same run for "
        "any number of workers)",
        choices=("lockstep", "independent"),
    )
    net: str = option(
        "slot", "network: slot (agents.networks) or set (agents.set_net)", choices=("slot", "set")
    )
    max_robots: int = option(
        MAX_ROBOTS, "set net: robot rows of the observation (most robots served)", low=1
    )
    d_model: int = option(32, "set net: token width", low=4, multiple_of=4)
    layers: int = option(2, "set net: encoder layers", low=1, high=16)
    randomise: bool = option(
        False, "draw chi, service times and M per episode (agents.variants.HEAVY_RANGE)"
    )
    init: str | None = option(
        None, "start from this checkpoint's weights (imitation warm start)", metavar="CHECKPOINT"
    )
    critic_warmup: int = option(0, "iterations with the actor frozen (after init)", low=0)
    reward_norm: bool = option(False, "scale rewards by the running return std")
    bootstrap_truncation: bool = option(True, "add V(last obs) at the horizon's truncation")
    twin_ratio: float = option(1.0, "twin steps per physical step", low=0.0)
    actor_data: str = option(
        "twin", "the actor's data (drl: phys, it has no twin)", choices=("twin", "phys", "both")
    )
    critic_data: str = option(
        "phys", "the critic's data (drl: phys)", choices=("twin", "phys", "both")
    )
    out: str | None = shared("out")
    checkpoint_every: int = option(10, "iterations between checkpoints", low=1)
    resume: str | None = option(None, "checkpoint to resume from", metavar="CHECKPOINT")
    progress: bool = option(True, "a progress bar of the iterations")
    tensorboard: bool = option(True, "TensorBoard logs beside log.csv (if installed)")

    def __post_init__(self) -> None:
        check_fields(self)

    @property
    def steps_per_iteration(self) -> int:
        """Physical steps of one iteration: num_envs x num_steps."""
        return self.num_envs * self.num_steps

    @property
    def iterations(self) -> int:
        """Iterations the run trains: total_steps rounded down to whole iterations, at least
        one."""
        return max(1, self.total_steps // self.steps_per_iteration)

    @property
    def planned_steps(self) -> int:
        """Physical steps the run trains (total_steps rounded to whole iterations)."""
        return self.iterations * self.steps_per_iteration

    def rounding(self) -> str:
        """How total_steps is rounded to the steps trained, in words."""
        return (
            f"{self.iterations} iterations of {self.num_envs} "
            f"env{'s' if self.num_envs != 1 else ''} x {self.num_steps} steps "
            "(total_steps rounded down to whole iterations, at least one)"
        )

    def resolved(self) -> Args:
        """The run as it trains, a new ``Args``: ``out`` defaults to
        ``runs/<algo>-<scenario>-s<seed>``; drl trains actor and critic on the physical plant
        (it has no twin); a warm start (``init`` without ``resume``) from a set-network
        checkpoint takes that network's shape (net, max_robots, d_model, layers)."""
        changes: dict[str, Any] = {}
        if self.out is None:
            changes["out"] = default_out(self)
        if not ALGOS[self.algo]["twin"]:
            changes["actor_data"] = changes["critic_data"] = "phys"
        if self.init and not self.resume:
            ck = load_checkpoint(self.init)
            if ck.get("net") == "set":
                changes["net"] = "set"
                changes["max_robots"] = int(ck["layout"][0])
                changes["d_model"], changes["layers"] = int(ck["d_model"]), int(ck["layers"])
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------------- advantages
def compute_gae(
    rewards: np.ndarray,
    values: np.ndarray,
    dones: np.ndarray,
    last_value: np.ndarray,
    last_done: np.ndarray,
    gamma: float | np.ndarray,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE(gamma, lambda) over a (T, N) rollout; ``dones[t]``: the episode ended before step t.

    ``gamma`` may be an array of per-step discounts (T, N): decisions are events, not ticks,
    so the trainer discounts each step by the simulated time it spans (``Args.time_discount``).
    Returns (advantages, returns). ``last_value`` / ``last_done`` are those of the state after
    the last step (CleanRL's convention).
    """
    steps = rewards.shape[0]
    gammas = np.broadcast_to(np.asarray(gamma, dtype=float), rewards.shape)
    adv = np.zeros_like(rewards)
    last = np.zeros_like(last_value)
    for t in reversed(range(steps)):
        if t == steps - 1:
            nonterminal, next_value = 1.0 - last_done, last_value
        else:
            nonterminal, next_value = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + gammas[t] * next_value * nonterminal - values[t]
        last = delta + gammas[t] * lam * nonterminal * last
        adv[t] = last
    return adv, adv + values


# ---------------------------------------------------------------------- update
def _batch(flat: dict[str, np.ndarray], idx: np.ndarray) -> dict[str, torch.Tensor]:
    return {k: torch.as_tensor(v[idx]) for k, v in flat.items()}


def ppo_update(
    model: ActorCritic,
    optimizers: tuple[torch.optim.Optimizer, torch.optim.Optimizer],
    actor_flat: dict[str, np.ndarray],
    critic_flat: dict[str, np.ndarray],
    args: Args,
    rng: np.random.Generator,
    train_actor: bool = True,
) -> dict[str, float]:
    """``update_epochs`` passes of clipped-surrogate actor and value-loss critic updates, each
    with its own optimiser and gradient-norm clip (the actor frozen if not ``train_actor``)."""
    actor_opt, critic_opt = optimizers
    n_actor, n_critic = len(actor_flat["actions"]), len(critic_flat["actions"])
    mb = min(args.minibatch_size, n_actor)
    stats: dict[str, list[float]] = {
        k: [] for k in ("pg_loss", "v_loss", "entropy", "approx_kl", "clipfrac")
    }
    for _ in range(args.update_epochs):
        order = rng.permutation(n_actor)
        critic_order = rng.permutation(n_critic)
        for k, start in enumerate(range(0, n_actor, mb)):
            a = _batch(actor_flat, order[start : start + mb])
            c_idx = critic_order[(k * mb + np.arange(mb)) % n_critic]
            c = _batch(critic_flat, c_idx)
            dist = model.dist(a["obs"], a["masks"])
            logratio = dist.log_prob(a["actions"]) - a["logprobs"]
            ratio = logratio.exp()
            adv = a["advantages"]
            adv = (adv - adv.mean()) / (adv.std() + 1e-8) if len(adv) > 1 else adv
            pg_loss = torch.max(
                -adv * ratio, -adv * ratio.clamp(1 - args.clip_coef, 1 + args.clip_coef)
            ).mean()
            entropy = dist.entropy().mean()
            v_loss = 0.5 * ((model.value(c["obs"]) - c["returns"]) ** 2).mean()
            actor_opt.zero_grad()
            critic_opt.zero_grad()
            (pg_loss - args.ent_coef * entropy + args.vf_coef * v_loss).backward()
            nn.utils.clip_grad_norm_(model.critic.parameters(), args.max_grad_norm, foreach=True)
            critic_opt.step()
            if train_actor:
                nn.utils.clip_grad_norm_(model.actor.parameters(), args.max_grad_norm, foreach=True)
                actor_opt.step()
            with torch.no_grad():
                stats["approx_kl"].append(float(((ratio - 1) - logratio).mean()))
                stats["clipfrac"].append(float(((ratio - 1).abs() > args.clip_coef).float().mean()))
            stats["pg_loss"].append(float(pg_loss.detach()))
            stats["v_loss"].append(float(v_loss.detach()))
            stats["entropy"].append(float(entropy.detach()))
    return {k: float(np.mean(v)) for k, v in stats.items()}


def _merge(*flats: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([f[k] for f in flats]) for k in flats[0]}


def _pick(flats: dict[str, dict[str, np.ndarray]], which: str) -> dict[str, np.ndarray]:
    """The data set named by actor_data / critic_data: twin, phys or both."""
    return _merge(flats["phys"], flats["twin"]) if which == "both" else flats[which]


# ---------------------------------------------------------------------- training
@dataclass
class TrainResult:
    checkpoint: str
    global_step: int
    iterations: int
    seconds: float
    log_csv: str
    history: list[dict[str, float]]


def env_specs(args: Args, plant: str, reward: str, count: int) -> list[EnvSpec]:
    """``count`` identical env specs of a PPO run (:func:`agents.run_args.run_env_specs` with
    its ``net``, ``max_robots`` and ``randomise``)."""
    return run_env_specs(
        args,
        plant,
        reward,
        count,
        obs=args.net,
        max_robots=args.max_robots,
        randomise=args.randomise,
    )


def _with_gae(
    roll: Rollout, last_value: np.ndarray, last_done: np.ndarray, args: Args
) -> dict[str, np.ndarray]:
    roll.advantages, roll.returns = compute_gae(
        roll.rewards,
        roll.values,
        roll.dones,
        last_value,
        last_done,
        roll.discounts,
        args.gae_lambda,
    )
    return roll.flat()


def build_model(args: Args, scenario: Scenario, n_actions: int) -> ActorCritic:
    """The untrained actor-critic of a run's ``net`` for ``scenario``."""
    if args.net == "set":
        layout: ObsLayout | SetLayout = SetLayout(args.max_robots, scenario.tasks.candidates)
        return ActorCritic(layout, n_actions, args.hidden, args.d_model, args.layers)
    return ActorCritic(observation_layout(scenario), n_actions, args.hidden)


def train(args: Args, callbacks: Sequence[Callback] = ()) -> TrainResult:
    """Train one allocator on ``args.resolved()``; writes checkpoints and logs under its
    ``out`` (:mod:`agents.callbacks`; ``callbacks`` are called after those)."""
    args = args.resolved()  # the checkpoints record the run as it trained
    variant = ALGOS[args.algo]
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    specs = env_specs(
        args, "both" if variant["twin"] else "physical", variant["reward"], args.num_envs
    )
    if args.rollout == "independent":
        return _train_independent(args, specs, callbacks)
    phys_envs = make_batch(specs, args.workers)
    batches = [phys_envs]
    try:
        phys = Collector(phys_envs, [args.seed * 1000 + i for i in range(args.num_envs)], args)
        twin = None
        if variant["twin"]:
            twin_specs = [dataclasses.replace(s, plant="twin") for s in specs]
            batches.append(twin_envs := make_batch(twin_specs, args.workers))
            twin = Collector(
                twin_envs,
                [args.seed * 1000 + 500 + i for i in range(args.num_envs)],
                args,
                source=phys_envs,
            )
        return _train(args, phys, twin, callbacks)
    finally:
        for batch in batches:
            batch.close()


def _train_independent(
    args: Args, specs: list[EnvSpec], callbacks: Sequence[Callback]
) -> TrainResult:
    """:func:`train` with ``rollout="independent"`` (:mod:`agents.rollout`)."""
    from agents.rollout import IndependentCollector, RolloutPool

    all_specs = {"phys": specs}
    seeds = {"phys": [args.seed * 1000 + i for i in range(args.num_envs)]}
    if ALGOS[args.algo]["twin"]:
        all_specs["twin"] = [dataclasses.replace(s, plant="twin") for s in specs]
        seeds["twin"] = [args.seed * 1000 + 500 + i for i in range(args.num_envs)]
    pool = RolloutPool(all_specs, seeds, args, args.workers)
    try:
        phys = IndependentCollector(pool, "phys", args)
        twin = IndependentCollector(pool, "twin", args) if "twin" in all_specs else None
        return _train(args, phys, twin, callbacks)
    finally:
        pool.close()


Optimizers = tuple[torch.optim.Optimizer, torch.optim.Optimizer]


def _train(
    args: Args,
    phys: Collector | IndependentCollector,
    twin: Collector | IndependentCollector | None,
    extra: Sequence[Callback],
) -> TrainResult:
    rng = np.random.default_rng(args.seed)
    sample_rng = torch.Generator().manual_seed(args.seed)
    model = build_model(args, phys.scenario, phys.n_actions)
    optimizers = (
        torch.optim.Adam(model.actor.parameters(), lr=args.lr_actor, eps=1e-5, foreach=True),
        torch.optim.Adam(model.critic.parameters(), lr=args.lr_critic, eps=1e-5, foreach=True),
    )
    assert args.out is not None  # train() resolved it
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    global_step, start_iter = _warm_start(args, model, optimizers)
    callbacks = CallbackList([*_callbacks(args, out, model, optimizers, start_iter), *extra])
    history: list[dict[str, float]] = []
    t0 = time.perf_counter()
    for iteration in range(start_iter + 1, args.iterations + 1):
        roll, stats = _iteration(args, model, optimizers, phys, twin, rng, sample_rng, iteration)
        global_step += args.steps_per_iteration
        row = _log_row(iteration, global_step, time.perf_counter() - t0, roll, stats, phys.episodes)
        history.append(row)
        it = Iteration(iteration, global_step, row, last=iteration == args.iterations)
        callbacks.on_iteration(it)
        if iteration % args.checkpoint_every == 0 or it.last:
            callbacks.on_checkpoint(it)
    callbacks.on_end(Iteration(args.iterations, global_step, last=True))
    return TrainResult(
        str(out / "policy.pt"),
        global_step,
        args.iterations,
        time.perf_counter() - t0,
        str(out / "log.csv"),
        history,
    )


def _warm_start(args: Args, model: ActorCritic, optimizers: Optimizers) -> tuple[int, int]:
    """Load ``init``'s weights (a fresh run) or ``resume``'s whole state; the global step and
    iteration the run starts from."""
    if args.init and not args.resume:  # a warm start: weights only, a fresh run
        ck = load_checkpoint(args.init, obs_dim=model.obs_dim, n_actions=model.n_actions)
        model.actor.load_state_dict(ck["actor"])
        if "critic" in ck:
            model.critic.load_state_dict(ck["critic"])
    if not args.resume:
        return 0, 0
    ck = load_checkpoint(args.resume, obs_dim=model.obs_dim, n_actions=model.n_actions)
    model.actor.load_state_dict(ck["actor"])
    model.critic.load_state_dict(ck["critic"])
    if "critic_optimizer" in ck:
        optimizers[0].load_state_dict(ck["optimizer"])
        optimizers[1].load_state_dict(ck["critic_optimizer"])
    return int(ck["global_step"]), int(ck["iteration"])


def _callbacks(
    args: Args, out: FsPath, model: ActorCritic, optimizers: Optimizers, start_iter: int
) -> list[Callback]:
    """A PPO run's own callbacks: log.csv, TensorBoard, the progress bar, the checkpoint
    every ``checkpoint_every`` iterations (with the optimisers) and the final policy."""
    callbacks: list[Callback] = [CsvLog(out / "log.csv", LOG_COLUMNS)]
    if args.tensorboard:
        callbacks.append(TensorBoard(out / "tb"))
    if args.progress:
        callbacks.append(
            ProgressBar(args.iterations - start_iter, start=start_iter, postfix=_postfix)
        )
    callbacks.append(
        SaveCheckpoint(
            out / "checkpoint.pt",
            lambda it: checkpoint_dict(model, args, it.step, it.index, optimizers),
        )
    )
    callbacks.append(
        SaveCheckpoint(
            out / "policy.pt", lambda it: checkpoint_dict(model, args, it.step, it.index), True
        )
    )
    return callbacks


def _postfix(row: Mapping[str, Any]) -> dict[str, str]:
    return {
        "completion": f"{row.get('completion_pct', float('nan')):.1f}",
        "ret": f"{row['reward_mean']:.3f}",
    }


def _iteration(
    args: Args,
    model: ActorCritic,
    optimizers: Optimizers,
    phys: Collector | IndependentCollector,
    twin: Collector | IndependentCollector | None,
    rng: np.random.Generator,
    sample_rng: torch.Generator,
    iteration: int,
) -> tuple[Rollout, dict[str, float]]:
    """One iteration: the physical rollouts, the twin's from the synced state, GAE on both,
    the update; the physical rollout and the update's statistics."""
    roll, last_v, last_d = phys.collect(model, args.num_steps, sample_rng)
    flats = {"phys": _with_gae(roll, last_v, last_d, args)}
    if twin is not None:
        twin.resync()
        twin_steps = max(1, int(round(args.num_steps * args.twin_ratio)))
        t_roll, t_last_v, t_last_d = twin.collect(model, twin_steps, sample_rng)
        flats["twin"] = _with_gae(t_roll, t_last_v, t_last_d, args)
    stats = ppo_update(
        model,
        optimizers,
        _pick(flats, args.actor_data),
        _pick(flats, args.critic_data),
        args,
        rng,
        train_actor=iteration > args.critic_warmup,
    )
    return roll, stats


def _log_row(
    iteration: int,
    step: int,
    seconds: float,
    roll: Rollout,
    stats: dict[str, float],
    episodes: list[dict[str, Any]],
) -> dict[str, float]:
    row = {
        "iteration": float(iteration),
        "global_step": float(step),
        "seconds": seconds,
        "reward_mean": float(roll.rewards.mean()),
        **stats,
    }
    row.update(episode_means(episodes))
    return row


#: the columns of a PPO run's log.csv
LOG_COLUMNS = (
    "iteration",
    "global_step",
    "seconds",
    "reward_mean",
    "pg_loss",
    "v_loss",
    "entropy",
    "approx_kl",
    "clipfrac",
    *EPISODE_METRICS,
)
