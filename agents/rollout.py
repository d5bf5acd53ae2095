"""Independent rollouts: every env rolls out on its own, here or in worker processes.

The lock-step :class:`agents.collect.Collector` asks the policy for all envs at once at every step,
with one sampling stream, so envs in worker processes (:class:`agents.vec.ProcessEnvs`) cost
a round trip per step. Here (``Args.rollout = "independent"``) each env is an
:class:`EnvStream` with its own sampling generator, seeded from the training seed and the
env's index, and rolls out ``steps`` decisions with the current weights without waiting for
the others. A worker process holds its share of the envs (env ``i`` on worker
``i % workers``, its twin env beside it) and a copy of the actor-critic; per iteration it gets
the weights once and sends the whole rollout back in one message. The actor is evaluated one
env at a time (a batch of one; the slot network in numpy, :class:`agents.networks.
SlotScorerNumpy`, since torch's cost per operation is most of the time at that size) and the
critic once per env after its rollout, so no number depends on which envs share a batch: the
run is the same for any number of workers, 0 (in this process) included (tests pin it).

:class:`IndependentCollector` merges the envs' rollouts into the (steps, envs) arrays of
:class:`agents.collect.Rollout` and then does what couples the envs, in step order as the lock-step
collector does: the running return scale (``reward_norm``) and the truncation bootstrap
added after it.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from agents.collect import ReturnScale, Rollout
from agents.networks import SlotScorer, SlotScorerNumpy
from agents.pool import WorkerError, Workers
from agents.vec import EnvSpec
from desim.rng import stream

if TYPE_CHECKING:
    from agents.actor_critic import ActorCritic
    from agents.env import StationEnv
    from agents.ppo import Args

__all__ = ["EnvRollout", "EnvStream", "IndependentCollector", "RolloutPool", "WorkerError"]

KINDS = ("phys", "twin")


def sampling_stream(seed: int, kind: str, index: int) -> np.random.Generator:
    """Env ``index``'s sampling generator (``kind`` phys or twin): one stream per env, from
    the training seed alone (:func:`desim.rng.stream`)."""
    return stream(seed, "sampling", KINDS.index(kind), index)


Logits = Callable[[np.ndarray], np.ndarray]


def actor_logits(model: ActorCritic) -> Logits:
    """The actor's logits of one observation: the slot network in numpy
    (:class:`agents.networks.SlotScorerNumpy`, several times quicker on a batch of one), the
    set network through torch."""
    if isinstance(model.actor, SlotScorer):
        return SlotScorerNumpy(model.actor)

    def through_torch(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model.actor(torch.from_numpy(obs[None]))[0].numpy()

    return through_torch


@dataclass
class EnvRollout:
    """One env's ``steps`` decisions (arrays over the steps). ``rewards`` are the env's own;
    ``tails`` are V(last observation) at the steps that truncated (0 elsewhere), which the
    collector adds after any reward scaling. ``episodes``: (step, metrics) of each episode
    that ended."""

    obs: np.ndarray
    actions: np.ndarray
    logprobs: np.ndarray
    values: np.ndarray
    rewards: np.ndarray
    discounts: np.ndarray
    dones: np.ndarray
    masks: np.ndarray
    truncated: np.ndarray
    tails: np.ndarray
    last_value: float
    last_done: float
    episodes: list[tuple[int, dict[str, Any]]] = field(default_factory=list)


@dataclass(frozen=True)
class StreamSettings:
    """What a rollout needs of the run's ``Args`` (picklable, small)."""

    gamma: float
    time_discount: bool
    bootstrap: bool

    @classmethod
    def of(cls, args: Args) -> StreamSettings:
        """The settings of a training run's ``args``."""
        return cls(args.gamma, args.time_discount, args.bootstrap_truncation)


class EnvStream:
    """One env with its own state between iterations: observation, mask, whether its last
    step ended an episode, the seed of its next episode and its sampling generator."""

    def __init__(
        self,
        env: StationEnv,
        seed: int,
        sampler: np.random.Generator,
        source: EnvStream | None = None,
    ):
        self.env, self.seed, self.sampler, self.source = env, seed, sampler, source
        self.slot_s = env.scenario.horizon.slot_s
        self.done = 0.0
        self.reset()

    def reset(self) -> None:
        """A new episode on the next seed (a twin env: from its physical env's state)."""
        options = {"snapshot": self.source.env.snapshot()} if self.source is not None else None
        self.obs, info = self.env.reset(seed=self.seed, options=options)
        self.mask = info["action_mask"]
        self.seed += 10_007  # as agents.collect.Collector: a new, reproducible seed per episode

    def resync(self) -> None:
        """A twin env: restart from its physical env's current state."""
        self.reset()
        self.done = 0.0

    def act(self, logits_of: Logits, obs: np.ndarray, mask: np.ndarray) -> tuple[int, float]:
        """A sampled action and its log-probability: the actor's logits on this one
        observation, the masked softmax and an inverse-CDF draw from this env's stream (masked
        actions have probability 0, so ``side="right"`` never lands on one)."""
        logits = np.where(mask, logits_of(obs).astype(np.float64), -np.inf)
        logits -= logits.max()
        cdf = np.cumsum(np.exp(logits))
        action = int(np.searchsorted(cdf, self.sampler.random() * cdf[-1], "right"))
        action = min(action, len(cdf) - 1)
        return action, float(logits[action] - np.log(cdf[-1]))

    def rollout(
        self, model: ActorCritic, logits_of: Logits, steps: int, settings: StreamSettings
    ) -> EnvRollout:
        """``steps`` decisions with ``model``'s actor (``logits_of``: its logits of one
        observation). The critic's values come after, in one batch of this env's observations
        (the steps', the truncated ones', the last)."""
        out = EnvRollout(
            obs=np.zeros((steps, self.obs.shape[0]), np.float32),
            actions=np.zeros(steps, np.int64),
            logprobs=np.zeros(steps, np.float32),
            values=np.zeros(steps, np.float32),
            rewards=np.zeros(steps, np.float32),
            discounts=np.full(steps, settings.gamma, np.float32),
            dones=np.zeros(steps, np.float32),
            masks=np.zeros((steps, model.n_actions), bool),
            truncated=np.zeros(steps, bool),
            tails=np.zeros(steps, np.float32),
            last_value=0.0,
            last_done=0.0,
        )
        env, tail_obs = self.env, []
        for t in range(steps):
            out.obs[t], out.dones[t], out.masks[t] = self.obs, self.done, self.mask
            action, out.logprobs[t] = self.act(logits_of, out.obs[t], out.masks[t])
            out.actions[t] = action
            before = env.sim.now if env.sim is not None else 0.0
            self.obs, reward, _, truncated, info = env.step(action)
            elapsed = (env.sim.now - before) if env.sim is not None else 0.0
            self.mask = info["action_mask"]
            out.rewards[t] = reward
            if settings.time_discount:  # gamma per slot of simulated time spanned
                out.discounts[t] = settings.gamma ** (elapsed / self.slot_s)
            self.done = float(truncated)
            if truncated:
                out.truncated[t] = True
                out.episodes.append((t, info["metrics"]))
                tail_obs.append(np.asarray(self.obs, np.float32))
                self.reset()
        with torch.no_grad():
            rows = np.concatenate([out.obs, np.asarray([*tail_obs, self.obs], np.float32)])
            values = model.value(torch.from_numpy(rows)).numpy()
        out.values[:] = values[:steps]
        if settings.bootstrap:  # a truncation, not an end: V of where it stopped
            out.tails[out.truncated] = values[steps:-1]
        out.last_value, out.last_done = float(values[-1]), self.done
        return out


class EnvGroup:
    """The envs of one process (all of them, or a worker's share ``indices``) and the copy of
    the actor-critic they roll out with."""

    def __init__(
        self,
        specs: dict[str, list[EnvSpec]],
        seeds: dict[str, list[int]],
        indices: list[int],
        train_seed: int,
        settings: StreamSettings,
    ):
        self.settings = settings
        self.model: ActorCritic | None = None
        self.streams: dict[str, list[EnvStream]] = {}
        station = None
        for kind in KINDS:
            if kind not in specs:
                continue
            streams = []
            for k, i in enumerate(indices):
                env = specs[kind][i].build(station)
                station = station or env.station
                source = self.streams["phys"][k] if kind == "twin" else None
                sampler = sampling_stream(train_seed, kind, i)
                streams.append(EnvStream(env, seeds[kind][i], sampler, source))
            self.streams[kind] = streams

    def collect(
        self, kind: str, steps: int, weights: ActorCritic | dict[str, torch.Tensor]
    ) -> list[EnvRollout]:
        """``steps`` decisions of each env of ``kind`` with ``weights`` (the first time the
        actor-critic itself, then its state dict)."""
        if isinstance(weights, torch.nn.Module):
            if self.model is None:
                self.model = copy.deepcopy(weights)
            weights = weights.state_dict()
        if self.model is None:
            raise WorkerError("the first collect must carry the actor-critic, not weights")
        self.model.load_state_dict(weights)
        logits_of = actor_logits(self.model)
        return [s.rollout(self.model, logits_of, steps, self.settings) for s in self.streams[kind]]

    def resync(self) -> None:
        """Restart every twin env from its physical env's current state."""
        for twin in self.streams["twin"]:
            twin.resync()


def _worker_group(*group_args: Any) -> EnvGroup:
    """What a rollout worker serves: its :class:`EnvGroup`, torch on one thread."""
    torch.set_num_threads(1)
    return EnvGroup(*group_args)


class RolloutPool:
    """The envs of a run, rolled out independently: in this process (``workers`` 0) or spread
    over ``workers`` processes. ``collect`` returns one :class:`EnvRollout` per env, in env
    order."""

    def __init__(
        self,
        specs: dict[str, list[EnvSpec]],
        seeds: dict[str, list[int]],
        args: Args,
        workers: int,
        start_method: str | None = None,
    ):
        n = len(specs["phys"])
        self.n, self.scenario = n, specs["phys"][0].scenario
        self.n_actions = self.scenario.tasks.candidates + 2
        self._sent_model = False
        settings = StreamSettings.of(args)
        self._local: EnvGroup | None = None
        self._workers: Workers | None = None
        if workers <= 0:
            self._local = EnvGroup(specs, seeds, list(range(n)), args.seed, settings)
            self._members = [list(range(n))]
            return
        workers = min(workers, n)
        self._members = [list(range(w, n, workers)) for w in range(workers)]
        group_args = [(specs, seeds, members, args.seed, settings) for members in self._members]
        # every worker has built its envs when this returns (or a WorkerError says why not)
        self._workers = Workers("rollout", _worker_group, group_args, start_method)

    @property
    def worker_pids(self) -> list[int]:
        """The worker processes' ids (none when the envs run in this process)."""
        return self._workers.pids if self._workers is not None else []

    def collect(self, kind: str, model: ActorCritic, steps: int) -> list[EnvRollout]:
        """``steps`` decisions of each env of ``kind`` with ``model``, over the workers."""
        if self._workers is None:
            assert self._local is not None
            return self._local.collect(kind, steps, model)
        weights: Any = model if not self._sent_model else model.state_dict()
        self._sent_model = True
        out: list[EnvRollout | None] = [None] * self.n
        answers = self._workers.broadcast("collect", kind, steps, weights)
        for members, rolls in zip(self._members, answers, strict=True):
            for i, roll in zip(members, rolls, strict=True):
                out[i] = roll
        return out  # type: ignore[return-value]

    def resync(self) -> None:
        """Restart every twin env from its physical env's current state."""
        if self._workers is None:
            assert self._local is not None
            self._local.resync()
            return
        self._workers.broadcast("resync")

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        if self._workers is not None:
            self._workers.close()


class IndependentCollector:
    """The lock-step collector's interface (:class:`agents.collect.Collector`) over one kind of
    env of a :class:`RolloutPool`."""

    def __init__(self, pool: RolloutPool, kind: str, args: Args):
        self.pool, self.kind = pool, kind
        self.scenario, self.n_actions = pool.scenario, pool.n_actions
        self.scale = ReturnScale(pool.n) if args.reward_norm else None
        self.episodes: list[dict[str, Any]] = []

    def resync(self) -> None:
        """Restart every twin env from its physical env's current state."""
        self.pool.resync()

    def collect(
        self, model: ActorCritic, steps: int, rng: torch.Generator | None = None
    ) -> tuple[Rollout, np.ndarray, np.ndarray]:
        """The envs' rollouts as one (steps, envs) :class:`agents.collect.Rollout`, its last
        values and dones. ``rng`` is not used (each env samples from its own stream)."""
        rolls = self.pool.collect(self.kind, model, steps)

        def stack(name: str) -> np.ndarray:
            return np.stack([getattr(r, name) for r in rolls], axis=1)

        buf = Rollout(
            obs=stack("obs"),
            actions=stack("actions"),
            logprobs=stack("logprobs"),
            rewards=stack("rewards"),
            discounts=stack("discounts"),
            dones=stack("dones"),
            values=stack("values"),
            masks=stack("masks"),
        )
        truncated, tails = stack("truncated"), stack("tails")
        for t in range(steps):  # what couples the envs, in step order as in lock step
            if self.scale is not None:
                buf.rewards[t] = self.scale(buf.rewards[t], buf.discounts[t], truncated[t])
            ended = truncated[t]
            buf.rewards[t, ended] += buf.discounts[t, ended] * tails[t, ended]
        ended_eps = sorted(
            ((t, i, metrics) for i, r in enumerate(rolls) for t, metrics in r.episodes),
            key=lambda e: (e[0], e[1]),
        )  # step order, then env order, as the lock-step collector appends them
        self.episodes.extend(metrics for _, _, metrics in ended_eps)
        last_value = np.array([r.last_value for r in rolls], np.float32)
        last_done = np.array([r.last_done for r in rolls], np.float32)
        return buf, last_value, last_done
