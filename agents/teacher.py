"""An online long-horizon look-ahead in the oracle's shape: the twin's sampled futures (issue 24).

``twin-rollout`` is :class:`agents.oracle.OraclePolicy` made non-clairvoyant. At a decision with
more than one valid action the candidates are the same (the union of each base allocator's top
``k`` actions, in the first base's order), and each candidate is applied in a fork of the
plant and rolled forward for ``horizon_s`` simulated seconds under each base, as the oracle
does, but over ``futures`` futures **sampled by the twin** instead of the plant's true one:

- arrivals: the fork's arrival streams are replaced by fresh ones
  (:meth:`desim.sim.Simulation.resample_arrivals`), so the times, points, kinds and alarms of
  the tasks still to come are drawn from the scenario's model, not the plant's future;
- travel and service noise: the fork's noise stream is replaced by a fresh one
  (``stream(seed, "noise")``), so every leg and service started in the fork draws its speed,
  energy and service factor from the model's distribution, not the plant's draws;
- faults: none in the forks (as in :mod:`agents.lookahead`; the heavy scenarios have none).

What the fork still shares with the plant is the state an online fleet manager knows: robots'
places, batteries, activities and the open tasks. (The end times of activities already under
way are the plant's; a fleet manager knows them up to the noise of one leg or service.)

Every candidate sees the same ``futures`` sampled futures (common random numbers: the future
``j`` of a decision is seeded from the policy's ``reset`` seed, the decision's time, robot and
``j``), so the choice between candidates is not decided by which branch drew the easier future.
A future's value of a candidate is the oracle's (tasks completed in the window, then fewest
task-minutes waited, then most battery left), that of the best base on it.

**The gate** (``z``): a decision's 3-hour value is mostly noise (a per-future SD of about 2.5
tasks against a mean gain of about 1.5, docs/results/teacher.md), so the argmax over a few
futures departs from the first base on noise (the winner's curse) and each departure costs:
ungated (``z`` 0: the summed values compared in the oracle's order) over 4 futures it was
below nearest on tuning seeds. With ``z`` > 0 another candidate wins only if its mean gain in
completions over the futures exceeds ``z`` standard errors of the paired per-future gain.

``true_arrivals`` / ``true_noise`` are clairvoyant ablations (not online): the plant's own
arrivals and faults / noise stream in the forks; both with one future and ``z`` 0 is the oracle
exactly (same trace, tests/agents/test_teacher.py).

Cost: ``futures x k x len(bases)`` rollouts of ``horizon_s`` per decision with a choice, that is
``futures`` times the oracle's (docs/results/teacher.md measures it). Registered:
``twin-rollout`` (base ``nearest``, ``k`` 2, ``horizon_s`` 10800, ``futures`` 8, ``z`` 2, chosen
on tuning seeds 500-509); parameters :class:`agents.params.TwinRolloutParams`, changed with
``--policy-set KEY=VALUE``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agents.oracle import OraclePolicy, Value
from agents.params import TwinRolloutParams
from desim.decision import Decision
from desim.policy import Policy
from desim.scenario import Scenario
from desim.trace import Recorder

__all__ = ["TwinRolloutPolicy"]


def _summed(values: Sequence[Value]) -> Value:
    return (
        sum(v[0] for v in values),
        sum(v[1] for v in values),
        sum(v[2] for v in values),
    )


class TwinRolloutPolicy(OraclePolicy):
    """The oracle's look-ahead over ``futures`` futures sampled by the twin (see the module)."""

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        bases: str | Sequence[str | Policy] = TwinRolloutParams.bases,
        k: int = TwinRolloutParams.k,
        horizon_s: float = TwinRolloutParams.horizon_s,
        futures: int = TwinRolloutParams.futures,
        z: float = TwinRolloutParams.z,
        true_arrivals: bool = TwinRolloutParams.true_arrivals,
        true_noise: bool = TwinRolloutParams.true_noise,
        work_conserving: bool = TwinRolloutParams.work_conserving,
        charge_below_frac: float | None = TwinRolloutParams.charge_below_frac,
    ):
        if futures < 1:
            raise ValueError(f"futures: {futures} must be at least 1")
        if z < 0:
            raise ValueError(f"z: {z} must be at least 0")
        self.futures, self.z = int(futures), float(z)
        self.true_arrivals, self.true_noise = bool(true_arrivals), bool(true_noise)
        super().__init__(
            scenario,
            bases=bases,
            k=k,
            horizon_s=horizon_s,
            tau_s=None,
            work_conserving=work_conserving,
            charge_below_frac=charge_below_frac,
        )

    def future_seed(self, decision: Decision, j: int) -> int:
        """The seed of sampled future ``j`` at ``decision`` (the same for every candidate)."""
        key = (self._seed, int(round(decision.t * 1000)), decision.robot, j)
        return int(np.random.SeedSequence(key).generate_state(1)[0])

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        chosen = self.candidates(decision)
        if len(chosen) == 1:
            return chosen[0]
        per = self.per_future(decision, chosen)
        if self.z == 0.0:
            values = {a: _summed(v) for a, v in per.items()}
            return max(chosen, key=lambda a: (values[a], -chosen.index(a)))
        return self._gated(chosen, per)

    def _gated(self, chosen: list[int], per: dict[int, list[Value]]) -> int:
        """The first candidate unless another completes more over the futures by more than
        ``z`` standard errors of the paired per-future difference (the winner's-curse gate)."""
        first = np.array([v[0] for v in per[chosen[0]]])
        best, best_gain = chosen[0], 0.0
        for a in chosen[1:]:
            d = np.array([v[0] for v in per[a]]) - first
            gain = float(d.mean())
            se = float(d.std(ddof=1)) / np.sqrt(d.size) if d.size > 1 else 0.0
            if gain > self.z * se and gain > best_gain:
                best, best_gain = a, gain
        return best

    def values(self, decision: Decision, actions: Sequence[int]) -> dict[int, Value]:
        """Each action's value summed over the sampled futures (the best base on each)."""
        return {a: _summed(v) for a, v in self.per_future(decision, actions).items()}

    def per_future(self, decision: Decision, actions: Sequence[int]) -> dict[int, list[Value]]:
        """Each action's value on each sampled future (the best base on it)."""
        seeds = [self.future_seed(decision, j) for j in range(self.futures)]
        return {
            a: [max(self._sampled_branch(decision, a, b, s) for b in self._bases) for s in seeds]
            for a in actions
        }

    def _sampled_branch(self, decision: Decision, action: int, base: Policy, seed: int) -> Value:
        plant = decision.sim
        recorder = Recorder(keep=False, digest=False)
        if self.true_arrivals:  # the clairvoyant ablation: the plant's own arrivals and faults
            fork = plant.fork(recorder=recorder)
        else:
            fork = plant.fork(recorder=recorder, arrivals=False, faults=False)
            fork.resample_arrivals(seed)  # the twin's arrivals, not the plant's
        if not self.true_noise:
            fork.resample_noise(seed)  # the twin's travel and service draws
        before = fork.queue_state()
        done_before = fork.completed
        mine = fork.build_decision(fork.robots[decision.robot], preemptive=decision.preemptive)
        fork.answer(mine, action)
        base.reset(seed)
        fork.advance(decision.t + self.horizon_s, base)
        self.forks += 1
        after = fork.queue_state()
        battery = sum(fork.battery_now(r) for r in fork.robots)
        return (
            float(fork.completed - done_before),
            -(after.backlog_min - before.backlog_min),
            battery,
        )
