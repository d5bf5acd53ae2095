"""Decision-time look-ahead in twin forks: a wrapper around any base allocator (MODEL.md 7, 9).

At a decision with more than one valid action the wrapper takes the base policy's ``k`` best
actions (its ranking, see :func:`ranked_actions`), plus the nearest valid task when
``nearest`` is on (a second opinion that a priority-first base such as greedy never ranks
high), and scores each on forks of the plant:

- the fork is the twin's nominal model (the plant's current estimates, no faults) with its
  future arrivals *sampled* from a seed (the twin cannot know the real ones); every candidate
  action sees the same ``samples`` sampled futures (common random numbers), so the choice
  between them is not decided by which branch drew the easier future;
- the action is applied in the fork, then the ``rollout`` policy (default: the base)
  answers every decision for ``horizon_s`` simulated seconds;
- the score is MODEL.md section 7's drift-plus-penalty over that interval,
  ``-(L(theta(t+H)) - L(theta(t)) + V * C[t, t+H)) / R`` (agents.lyapunov.reward_terms), the
  energy of activities still running at t+H counted pro rata
  (:func:`agents.ly_allocator.queue_state_running`), summed over the samples.

The best score wins; ties go to the base's ranking. With ``k = 1`` and ``nearest`` off no
fork is made and the wrapper is its base exactly (same trace). Forks are seeded from the
wrapper's ``reset`` seed, the decision's time and robot, so a run is deterministic per seed.

**Samples and weights.** Measured on gas_station_heavy over ``nearest`` (seeds 100-101,
``python tools/lookahead_probe.py``, docs/results/lookahead_probe.md; two seeds, so
indicative): with one sampled future the branches' scores differ by less than the noise of
that one future, and the argmax of noisy scores picks wrongly often enough (the winner's
curse): one future and a 15-minute horizon completed 86.1 % against the base's 90.4 %, one
future and 10 minutes 89.8 %. Three common futures under the heavy scenarios' weights
(routine levels alike, alarms 4) completed 91.8 %; with routine priority 2 weighted twice in
L (gas_station's weights) 89.8 %, trading completion for priority-2 service. Hence the
defaults below.

Registered: ``lookahead`` (base ``greedy``, with the nearest task added) and
``dtppo-lookahead`` (base the scenario's shipped ``dtppo``). Parameters (defaults): ``k`` 2,
``horizon_s`` 600.0, ``samples`` 3, ``nearest`` False, ``work_conserving`` True (the learned
allocators' action rule), ``charge_below_frac`` 0.8.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.ly_allocator import queue_state_running
from agents.lyapunov import reward_terms
from agents.params import LookaheadParams
from desim.decision import Decision
from desim.policy import Policy, make_policy
from desim.scenario import Scenario
from desim.trace import Recorder

__all__ = ["LookaheadPolicy", "ranked_actions"]


def ranked_actions(policy: Any, decision: Decision, mask: np.ndarray) -> list[int]:
    """The valid actions under ``mask``, best first by ``policy``.

    A policy with ``action_scores(decision) -> array`` (the learned ones: their network's
    outputs) is ranked by its scores; any other by its own answer first, then the other tasks
    by greedy's rule (highest priority, then nearest), then charge and wait."""
    valid = [int(a) for a in np.flatnonzero(mask)]
    scores_of = getattr(policy, "action_scores", None)
    if scores_of is not None:
        scores = np.asarray(scores_of(decision), dtype=float)
        return sorted(valid, key=lambda a: (-scores[a], a))
    first = int(policy.act(decision))

    def key(a: int) -> tuple[int, float, float, int]:
        if a == first:
            return (0, 0.0, 0.0, a)
        if a < decision.n_slots:
            c = decision.candidates[a]
            return (1, -c.priority, c.distance_m, a)
        return (2, 0.0, 0.0, a)

    return sorted(valid, key=key)


def _nearest_task(decision: Decision, mask: np.ndarray) -> int | None:
    best: tuple[float, int] | None = None
    for i, c in enumerate(decision.candidates):
        if mask[i] and (best is None or (c.distance_m, i) < best):
            best = (c.distance_m, i)
    return None if best is None else best[1]


class LookaheadPolicy:
    """Scores the base policy's top-k actions on sampled twin forks (see the module)."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        base: str | Policy = LookaheadParams.base,
        rollout: str | Policy | None = LookaheadParams.rollout,
        k: int = LookaheadParams.k,
        horizon_s: float = LookaheadParams.horizon_s,
        samples: int = LookaheadParams.samples,
        nearest: bool = LookaheadParams.nearest,
        work_conserving: bool = LookaheadParams.work_conserving,
        charge_below_frac: float | None = LookaheadParams.charge_below_frac,
    ):
        if k < 1:
            raise ValueError(f"k: {k} must be at least 1")
        if samples < 0 or horizon_s <= 0:
            raise ValueError("samples must be >= 0 and horizon_s > 0")
        self.k, self.horizon_s, self.samples, self.nearest = k, horizon_s, samples, nearest
        self.work_conserving = work_conserving
        self.charge_below_frac = charge_below_frac
        self._specs = (base, rollout if rollout is not None else base)
        self._base: Policy | None = None
        self._rollout: Policy | None = None
        self._seed = 0
        self.forks = 0  # forks run so far (for benchmarks)
        if scenario is not None:
            self._build(scenario)

    def _build(self, scenario: Scenario) -> None:
        made = [make_policy(p, scenario) if isinstance(p, str) else p for p in self._specs]
        self._base, self._rollout = made

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self._seed = int(seed)
        for p in (self._base, self._rollout):
            if p is not None:
                p.reset(seed)

    def candidates(self, decision: Decision) -> list[int]:
        """The actions that are scored: the base's top ``k``, and the nearest valid task."""
        if self._base is None:
            self._build(decision.sim.scenario)
            self.reset(self._seed)
        mask = (
            decision.conserving_mask(self.charge_below_frac)
            if self.work_conserving
            else decision.mask
        )
        ranked = ranked_actions(self._base, decision, mask)
        chosen = ranked[: self.k]
        if self.nearest:
            near = _nearest_task(decision, mask)
            if near is not None and near not in chosen:
                chosen.append(near)
        return chosen

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        chosen = self.candidates(decision)
        if len(chosen) == 1:
            return chosen[0]
        scores = self.scores(decision, chosen)
        return max(chosen, key=lambda a: (scores[a], -chosen.index(a)))

    def scores(self, decision: Decision, actions: list[int]) -> dict[int, float]:
        """Summed drift-plus-penalty reward of each action over the sampled futures."""
        seeds = [self._fork_seed(decision, j) for j in range(max(self.samples, 1))]
        return {a: sum(self._rollout_score(decision, a, s) for s in seeds) for a in actions}

    def _fork_seed(self, decision: Decision, j: int) -> int:
        key = (self._seed, int(round(decision.t * 1000)), decision.robot, j)
        return int(np.random.SeedSequence(key).generate_state(1)[0])

    def _rollout_score(self, decision: Decision, action: int, seed: int) -> float:
        sim = decision.sim
        fork = sim.fork(recorder=Recorder(keep=False, digest=False), arrivals=False, faults=False)
        if self.samples > 0:
            fork.resample_arrivals(seed)
        before = fork.queue_state()
        mine = fork.build_decision(fork.robots[decision.robot], preemptive=decision.preemptive)
        fork.answer(mine, action)
        assert self._rollout is not None
        self._rollout.reset(seed)
        fork.advance(decision.t + self.horizon_s, self._rollout)
        self.forks += 1
        after = queue_state_running(fork)
        return reward_terms(before, after, sim.scenario.lyapunov).reward_lyapunov
