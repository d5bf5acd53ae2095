"""Batches of environments stepped in lock step: in this process, or in worker processes.

The PPO collector (:mod:`agents.ppo`) talks to an :class:`EnvBatch`: ``reset`` some envs with
given seeds (and, for twin rollouts, the physical snapshots to start from), ``step`` all of
them with one action each, read their ``masks`` and take ``snapshots``. :class:`LocalEnvs`
runs the envs here; :class:`ProcessEnvs` spreads them over worker processes (env ``i`` on
worker ``i % workers``) and steps the workers concurrently, which is how a 2-core machine gets
more than one core's worth of simulation. An env's trajectory depends only on its seed and
its actions, so both give identical rollouts (a test pins it). Every step is a round trip to
the workers, which on small batches costs about what the env steps do; :mod:`agents.rollout`
(``Args.rollout = "independent"``) lets each worker roll out on its own instead.

Written by hand rather than with ``gymnasium.vector.AsyncVectorEnv`` because the collector
needs per-env resets with a seed and a snapshot, ``snapshot()`` calls, the elapsed simulated
time of each step and the episode metrics, which AsyncVectorEnv's autoreset and info merging
do not carry.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from agents.env import StationEnv
from agents.params import CHARGE_BELOW_FRAC
from agents.pool import Workers
from agents.set_obs import MAX_ROBOTS
from agents.variants import ScenarioRange
from desim.scenario import Scenario
from desim.snapshot import Snapshot

__all__ = ["EnvBatch", "EnvSpec", "LocalEnvs", "ProcessEnvs", "Step", "make_batch"]


@dataclass(frozen=True)
class EnvSpec:
    """What builds one env (picklable, so a worker can build it)."""

    scenario: Scenario
    plant: str
    reward: str
    work_conserving: bool
    charge_below_frac: float | None = CHARGE_BELOW_FRAC
    obs: str = "slot"
    max_robots: int = MAX_ROBOTS
    randomise: ScenarioRange | None = None

    def build(self, station=None) -> StationEnv:
        """The env this spec describes (on ``station`` if given, else its own map)."""
        return StationEnv(
            self.scenario,
            plant=self.plant,
            reward=self.reward,
            station=station,
            work_conserving=self.work_conserving,
            charge_below_frac=self.charge_below_frac,
            obs=self.obs,
            max_robots=self.max_robots,
            randomise=self.randomise,
        )


class Step(NamedTuple):
    """One env's step: the next observation (of the next decision, or the last one when
    truncated), the reward, whether the episode ended (then ``metrics``), the simulated time
    the step spanned (s), and the new mask."""

    obs: np.ndarray
    reward: float
    truncated: bool
    metrics: dict[str, Any] | None
    elapsed_s: float
    mask: np.ndarray


def _step_one(env: StationEnv, action: int) -> Step:
    before = env.sim.now if env.sim is not None else 0.0
    obs, reward, _, truncated, info = env.step(action)
    elapsed = (env.sim.now - before) if env.sim is not None else 0.0
    return Step(obs, reward, truncated, info.get("metrics"), elapsed, info["action_mask"])


def _reset_one(
    env: StationEnv, seed: int, snapshot: Snapshot | None
) -> tuple[np.ndarray, np.ndarray]:
    options = {"snapshot": snapshot} if snapshot is not None else None
    obs, info = env.reset(seed=seed, options=options)
    return obs, info["action_mask"]


class EnvBatch:
    """The interface of a batch (see the module docstring)."""

    n: int
    n_actions: int
    scenario: Scenario

    def reset(
        self, idx: list[int], seeds: list[int], snapshots: list[Snapshot] | None = None
    ) -> list[np.ndarray]:
        """Reset the envs ``idx`` with ``seeds`` (or from ``snapshots``); their observations."""
        raise NotImplementedError

    def step(self, actions: np.ndarray) -> list[Step]:
        """One step of every env with its action."""
        raise NotImplementedError

    def masks(self) -> np.ndarray:
        """The valid actions of every env's pending decision."""
        raise NotImplementedError

    def snapshots(self, idx: list[int]) -> list[Snapshot]:
        """The plant states of the envs ``idx``."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the envs (idempotent)."""
        pass


class LocalEnvs(EnvBatch):
    """The envs in this process (they share one station map)."""

    def __init__(self, specs: list[EnvSpec]):
        first = specs[0].build()
        self.envs = [first] + [s.build(first.station) for s in specs[1:]]
        self.n = len(self.envs)
        self.n_actions = int(first.action_space.n)
        self.scenario = first.scenario

    def reset(self, idx, seeds, snapshots=None):
        """Reset the envs ``idx`` with ``seeds`` (or from ``snapshots``); their observations."""
        return [obs for obs, _ in self.reset_with_masks(idx, seeds, snapshots)]

    def reset_with_masks(
        self, idx: list[int], seeds: list[int], snapshots: list[Snapshot] | None = None
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """(observation, mask) of each env reset (a worker sends both back at once)."""
        snaps = snapshots if snapshots is not None else [None] * len(idx)
        return [_reset_one(self.envs[i], s, sn) for i, s, sn in zip(idx, seeds, snaps, strict=True)]

    def step(self, actions):
        """One step of every env with its action."""
        return [_step_one(env, int(a)) for env, a in zip(self.envs, actions, strict=True)]

    def masks(self):
        """The valid actions of every env's pending decision."""
        return np.stack([env.action_masks() for env in self.envs])

    def snapshots(self, idx):
        """The plant states of the envs ``idx``."""
        return [self.envs[i].snapshot() for i in idx]


class ProcessEnvs(EnvBatch):
    """The envs spread over ``workers`` processes (:class:`agents.pool.Workers`, started as
    :func:`agents.pool.start_method` says); a worker that dies or raises is an
    :class:`agents.pool.WorkerError` naming it, not a hang."""

    def __init__(self, specs: list[EnvSpec], workers: int, start_method: str | None = None):
        if workers < 1:
            raise ValueError(f"workers: {workers} is not a positive number of processes")
        self.n = len(specs)
        self.scenario = specs[0].scenario
        workers = min(workers, self.n)
        self._home = [(i % workers, i // workers) for i in range(self.n)]  # (worker, local)
        shares = [([s for i, s in enumerate(specs) if i % workers == w],) for w in range(workers)]
        self._workers = Workers("env", LocalEnvs, shares, start_method)
        self.n_actions = self.scenario.tasks.candidates + 2
        self._masks = np.zeros((self.n, self.n_actions), dtype=bool)

    @property
    def worker_pids(self) -> list[int]:
        """The worker processes' ids, in worker order."""
        return self._workers.pids

    def _by_worker(self, idx: list[int]) -> dict[int, list[int]]:
        groups: dict[int, list[int]] = {}
        for i in idx:
            groups.setdefault(self._home[i][0], []).append(i)
        return groups

    def reset(self, idx, seeds, snapshots=None):
        """Reset the envs ``idx`` with ``seeds`` (or from ``snapshots``); their observations."""
        snaps = snapshots if snapshots is not None else [None] * len(idx)
        seed_of = dict(zip(idx, seeds, strict=True))
        snap_of = dict(zip(idx, snaps, strict=True))
        groups = self._by_worker(idx)
        for w, members in groups.items():
            local = [self._home[i][1] for i in members]
            payload = (local, [seed_of[i] for i in members], [snap_of[i] for i in members])
            self._workers[w].send("reset_with_masks", *payload)
        obs: dict[int, np.ndarray] = {}
        for w, members in groups.items():
            for i, (o, mask) in zip(members, self._workers[w].receive(), strict=True):
                obs[i] = o
                self._masks[i] = mask
        return [obs[i] for i in idx]

    def step(self, actions):
        """One step of every env with its action, each worker stepping its own."""
        groups = self._by_worker(list(range(self.n)))
        for w, members in groups.items():
            self._workers[w].send("step", [int(actions[i]) for i in members])
        out: list[Step | None] = [None] * self.n
        for w, members in groups.items():
            for i, st in zip(members, self._workers[w].receive(), strict=True):
                out[i] = st
                self._masks[i] = st.mask
        return out

    def masks(self):
        """The valid actions of every env's pending decision."""
        return self._masks.copy()

    def snapshots(self, idx):
        """The plant states of the envs ``idx``."""
        groups = self._by_worker(idx)
        for w, members in groups.items():
            self._workers[w].send("snapshots", [self._home[i][1] for i in members])
        snaps: dict[int, Snapshot] = {}
        for w, members in groups.items():
            for i, s in zip(members, self._workers[w].receive(), strict=True):
                snaps[i] = s
        return [snaps[i] for i in idx]

    def close(self) -> None:
        """Stop the workers (idempotent)."""
        self._workers.close()


def make_batch(specs: list[EnvSpec], workers: int) -> EnvBatch:
    """In-process envs for ``workers`` 0, else that many worker processes."""
    return LocalEnvs(specs) if workers <= 0 else ProcessEnvs(specs, workers)
