"""DTPPO: twin-assisted PPO with masked actions (MODEL.md section 10, CleanRL-readable).

Reads top to bottom: the :class:`Args` of a run, the networks, GAE, rollout collection, the
update, then :func:`train`. Algorithm 1 made concrete::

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

import csv
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any, TypedDict

import numpy as np
import torch
from torch import nn

from agents.checkpoints import load_checkpoint, save_checkpoint
from agents.env import observation_layout
from agents.networks import ObsLayout, SlotScorer, mlp
from agents.options import check_fields, option
from agents.params import CHARGE_BELOW_FRAC
from agents.set_net import SetCritic, SetScorer
from agents.set_obs import MAX_ROBOTS, SetLayout
from agents.variants import HEAVY_RANGE
from agents.vec import EnvBatch, EnvSpec, make_batch
from desim.scenario import Scenario, load_scenario, with_overrides, with_run_options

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


#: the fields both trainers' ``Args`` have (:class:`agents.dqn.Args` takes them from here):
#: their one help text and range each, given to :func:`agents.options.option`
SHARED_FIELDS: dict[str, dict[str, Any]] = {
    "scenario": {"default": "gas_station", "help": "scenario: built-in name or TOML path"},
    "seed": {"default": 0, "help": "training seed", "low": 0},
    "horizon_slots": {"help": "training episode length T in slots", "none": "the scenario's"},
    "rate": {"help": "routine task rate chi (1/min)", "none": "the scenario's"},
    "robots": {"help": "fleet size M", "none": "the scenario's"},
    "overrides": {
        "factory": dict,
        "help": "a scenario field to train with, e.g. lyapunov.v=10 (repeatable; JSON values)",
        "flag": "set",
    },
    "work_conserving": {"default": True, "help": 'no "wait" while a task is valid (agents.env)'},
    "charge_below_frac": {
        "default": CHARGE_BELOW_FRAC,
        "help": 'no "charge" at this battery fraction or more (none: no such rule)',
        "low": 0.0,
        "high": 1.0,
    },
    "out": {"help": "output folder", "none": "runs/<algo>-<scenario>-s<seed>", "metavar": "DIR"},
}


def shared(name: str) -> Any:
    """The field ``name`` of :data:`SHARED_FIELDS` (a None default where none is given)."""
    spec = dict(SHARED_FIELDS[name])
    if "factory" not in spec:
        spec.setdefault("default", None)
    return option(**spec)


def default_out(args: Any) -> str:
    """The output folder of a run whose ``out`` is not given (PPO and DQN ``Args``)."""
    return f"runs/{args.algo}-{args.scenario}-s{args.seed}"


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


# ---------------------------------------------------------------------- networks
class ActorCritic(nn.Module):
    """A masked categorical actor and a critic: slot scorer and MLP (``layout`` an ObsLayout)
    or the set network's scorer and critic (``layout`` a SetLayout)."""

    def __init__(
        self,
        layout: ObsLayout | SetLayout,
        n_actions: int,
        hidden: int = 64,
        d_model: int = 64,
        layers: int = 2,
    ):
        super().__init__()
        if n_actions != layout.slots + 2:
            raise ValueError(f"{n_actions} actions for {layout.slots} candidate slots")
        self.layout, self.obs_dim, self.n_actions, self.hidden = (
            layout,
            layout.size,
            n_actions,
            hidden,
        )
        self.net_kind = "set" if isinstance(layout, SetLayout) else "slot"
        self.d_model, self.layers = d_model, layers
        if isinstance(layout, SetLayout):
            self.actor: nn.Module = SetScorer(layout, d_model, layers, fixed_bias=(-2.0, -2.0))
            self.critic: nn.Module = SetCritic(layout, d_model, layers)
        else:
            self.actor = SlotScorer(layout, hidden, out_gain=0.01, fixed_bias=(-2.0, -2.0))
            self.critic = mlp(layout.size, 1, hidden, 1.0)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic's value of each observation of the batch."""
        return self.critic(obs).squeeze(-1)

    def dist(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.distributions.Categorical:
        """The actor's masked action distribution for each observation of the batch."""
        # validate_args off: the argument checks cost more than the network on small batches
        return torch.distributions.Categorical(
            logits=masked_logits(self.actor(obs), mask), validate_args=False
        )


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with masked actions at a large negative value: never sampled, no NaN."""
    return torch.where(mask, logits, torch.full_like(logits, -1e8))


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


# ---------------------------------------------------------------------- rollouts
@dataclass
class Rollout:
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


def training_scenario(args: Any) -> Scenario:
    """The scenario a run trains on: ``args.scenario`` with its ``overrides``, horizon, fleet
    size and task rate (PPO and DQN ``Args`` both carry these fields)."""
    return with_run_options(
        with_overrides(load_scenario(args.scenario), **args.overrides),
        horizon_slots=args.horizon_slots,
        robots=args.robots,
        rate=args.rate,
    )


def env_specs(args: Any, plant: str, reward: str, count: int) -> list[EnvSpec]:
    """``count`` identical env specs of a run (PPO and DQN ``Args``)."""
    spec = EnvSpec(
        training_scenario(args),
        plant,
        reward,
        args.work_conserving,
        args.charge_below_frac,
        obs=getattr(args, "net", "slot"),
        max_robots=getattr(args, "max_robots", MAX_ROBOTS),
        randomise=HEAVY_RANGE if getattr(args, "randomise", False) and plant != "twin" else None,
    )
    return [spec] * count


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


def checkpoint_dict(
    model: ActorCritic,
    args: Any,
    global_step: int,
    iteration: int,
    optimizers: tuple[torch.optim.Optimizer, torch.optim.Optimizer] | None = None,
) -> dict[str, Any]:
    """The checkpoint of ``model`` (``args``: a dataclass of training arguments)."""
    data: dict[str, Any] = {
        "algo": args.algo,
        "obs_dim": model.obs_dim,
        "n_actions": model.n_actions,
        "hidden": model.hidden,
        "layout": model.layout.as_list(),
        "net": model.net_kind,
        "actor": model.actor.state_dict(),
        "critic": model.critic.state_dict(),
        "args": json.dumps(dataclasses.asdict(args)),
        "global_step": global_step,
        "iteration": iteration,
        "scenario": args.scenario,
    }
    if model.net_kind == "set":
        data["d_model"], data["layers"] = model.d_model, model.layers
    if optimizers is not None:
        data["optimizer"] = optimizers[0].state_dict()
        data["critic_optimizer"] = optimizers[1].state_dict()
    return data


def build_model(args: Any, scenario: Scenario, n_actions: int) -> ActorCritic:
    """The untrained actor-critic of a run's ``net`` for ``scenario``."""
    if getattr(args, "net", "slot") == "set":
        layout: ObsLayout | SetLayout = SetLayout(args.max_robots, scenario.tasks.candidates)
        return ActorCritic(layout, n_actions, args.hidden, args.d_model, args.layers)
    return ActorCritic(observation_layout(scenario), n_actions, args.hidden)


def train(args: Args) -> TrainResult:
    """Train one allocator on ``args.resolved()``; writes checkpoints and logs under its
    ``out``."""
    args = args.resolved()  # the checkpoints record the run as it trained
    variant = ALGOS[args.algo]
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    specs = env_specs(
        args, "both" if variant["twin"] else "physical", variant["reward"], args.num_envs
    )
    if args.rollout == "independent":
        return _train_independent(args, specs)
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
        return _train(args, phys, twin)
    finally:
        for batch in batches:
            batch.close()


def _train_independent(args: Args, specs: list[EnvSpec]) -> TrainResult:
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
        return _train(args, phys, twin)
    finally:
        pool.close()


def _train(
    args: Args,
    phys: Collector | IndependentCollector,
    twin: Collector | IndependentCollector | None,
) -> TrainResult:
    rng = np.random.default_rng(args.seed)
    sample_rng = torch.Generator().manual_seed(args.seed)
    model = build_model(args, phys.scenario, phys.n_actions)
    obs_dim = model.obs_dim
    optimizers = (
        torch.optim.Adam(model.actor.parameters(), lr=args.lr_actor, eps=1e-5, foreach=True),
        torch.optim.Adam(model.critic.parameters(), lr=args.lr_critic, eps=1e-5, foreach=True),
    )
    assert args.out is not None  # train() resolved it
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    global_step, start_iter = 0, 0
    if args.init and not args.resume:  # a warm start: weights only, a fresh run
        ck = load_checkpoint(args.init, obs_dim=obs_dim, n_actions=model.n_actions)
        model.actor.load_state_dict(ck["actor"])
        if "critic" in ck:
            model.critic.load_state_dict(ck["critic"])
    if args.resume:
        ck = load_checkpoint(args.resume, obs_dim=obs_dim, n_actions=model.n_actions)
        model.actor.load_state_dict(ck["actor"])
        model.critic.load_state_dict(ck["critic"])
        if "critic_optimizer" in ck:
            optimizers[0].load_state_dict(ck["optimizer"])
            optimizers[1].load_state_dict(ck["critic_optimizer"])
        global_step, start_iter = int(ck["global_step"]), int(ck["iteration"])
    per_iter, iterations = args.steps_per_iteration, args.iterations
    log_path = out / "log.csv"
    writer = _tensorboard(out) if args.tensorboard else None
    history: list[dict[str, float]] = []
    bar = progress_bar(iterations - start_iter, args.progress)
    t0 = time.perf_counter()
    for iteration in range(start_iter + 1, iterations + 1):
        roll, last_v, last_d = phys.collect(model, args.num_steps, sample_rng)
        flats = {"phys": _with_gae(roll, last_v, last_d, args)}
        global_step += per_iter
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
        row = _log_row(iteration, global_step, time.perf_counter() - t0, roll, stats, phys.episodes)
        history.append(row)
        append_log(log_path, row, LOG_COLUMNS)
        if writer is not None:
            for key, value in row.items():
                writer.add_scalar(key, value, global_step)
        if iteration % args.checkpoint_every == 0 or iteration == iterations:
            save_checkpoint(
                out / "checkpoint.pt",
                checkpoint_dict(model, args, global_step, iteration, optimizers),
            )
        if bar is not None:
            bar.update(1)
            bar.set_postfix(
                completion=f"{row.get('completion_pct', float('nan')):.1f}",
                ret=f"{row['reward_mean']:.3f}",
            )
    if bar is not None:
        bar.close()
    if writer is not None:
        writer.close()
    final = out / "policy.pt"
    save_checkpoint(final, checkpoint_dict(model, args, global_step, iterations))
    return TrainResult(
        str(final), global_step, iterations, time.perf_counter() - t0, str(log_path), history
    )


EPISODE_METRICS = (
    "completion_pct",
    "mean_wait_min",
    "energy_wh",
    "cost",
    "mean_backlog",
    "mean_deficit_wh",
)


def episode_means(episodes: list[dict[str, Any]], last: int = 8) -> dict[str, float]:
    """Means of the headline metrics over the last ``last`` finished training episodes."""
    recent = episodes[-last:]
    if not recent:
        return {}
    return {key: float(np.mean([m[key] for m in recent])) for key in EPISODE_METRICS}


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


def append_log(path: FsPath, row: dict[str, float], columns: tuple[str, ...]) -> None:
    """Append ``row`` to the CSV log at ``path`` (its header of ``columns`` first if new)."""
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow({k: row.get(k, "") for k in columns})


def _tensorboard(out: FsPath):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: the CSV log always exists
        return None
    return SummaryWriter(str(out / "tb"))


def progress_bar(total: int, enabled: bool, desc: str = "iterations", unit: str = "it"):
    """A tqdm bar of ``total`` units, or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit)
