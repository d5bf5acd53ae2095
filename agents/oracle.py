"""A clairvoyant reference allocator: look-ahead over the plant's *true* future (issue 24).

**Not an online method.** ``oracle`` reads the running plant itself (``decision.sim``) and
forks it with its random streams as they are (:meth:`desim.sim.Simulation.fork`: the
snapshot keeps every generator's state, and the fork is *not* resampled). A fork therefore
sees exactly the arrivals (times, points, kinds, alarms) and the faults the plant will see,
and draws travel and service noise from the plant's own stream (the same draws in the same
order of activity starts). No deployable allocator can know any of that; the oracle exists to
measure how much an online allocator could still gain over ``nearest`` in a condition, the
*headroom* (docs/results/generalisation.md reports each allocator's share of the oracle's gain
over greedy).

At a decision with more than one valid action (the work-conserving mask of the learned
allocators, :meth:`desim.decision.Decision.conserving_mask`), the candidates are the union of
the top ``k`` actions of each base allocator's ranking (:func:`agents.lookahead.ranked_actions`),
in the first base's order. Each candidate is applied in a fork of the true plant, and the fork
is then run for ``horizon_s`` simulated seconds (clipped at the plant's horizon) under each
base allocator in turn; the candidate's value is that of its best base (so the oracle is at
least as far-sighted as the better of its bases on every branch). A branch's value is, in this
order: tasks completed in the window (what completion_pct counts), then the fewest task-minutes
waited in the window (backlog integral), then the most battery energy left in the fleet at the
window's end. Ties go to the first base's ranking. Without a fork (one valid action) the
oracle acts like its first base.

Everything is deterministic: the bases are reset to the oracle's ``reset`` seed before every
rollout, and forks draw from the plant's own (copied) streams. The forks never act on the plant:
a fork is an independent simulation with its own recorder (tests/agents/test_oracle.py replays the
oracle's chosen actions on a fresh plant and finds the same trace).

**Why a long horizon.** A branch is valued by what its rollout completes, so the window must
cover the consequences of a choice, battery included (a charge cycle of the heavy robots is
about two hours). Tuned on seeds 500-502 of gas_station_heavy at T = 300 (never evaluation
seeds; nearest completes 93.47, 91.43, 93.44 %): 10- and 20-minute windows, or a 1-hour window
with completions discounted over 20 minutes, are *worse* than nearest on some seeds (90.4-94.0 %:
the argmax of a window's completions rewards branches that finish work just inside the window
and leave the fleet worse placed or drained); rollouts to the end of the run completed 97.46,
97.90, 97.88 %, and the 3-hour window of the default 98.73 % on seed 500
(docs/results/generalisation.md has the rest). The cost is up to ``k x len(bases)`` rollouts of
``horizon_s`` per decision: tens of CPU seconds a run at T = 300 and minutes at T = 1440 (the
report's cost table), so the oracle is for judging, never for running a station.

Registered: ``oracle`` (base ``nearest``, ``k`` 2, ``horizon_s`` 10800, no discount). The
parameters are :class:`OraclePolicy`'s (``bases`` may name several allocators: each branch is
then valued by its best base).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from agents.lookahead import ranked_actions
from agents.params import OracleParams
from desim.decision import Decision
from desim.policy import Policy, make_policy
from desim.scenario import Scenario
from desim.trace import InspectEnd, Recorder

__all__ = ["OraclePolicy"]

#: a branch's value: (completed in the window, -backlog task-minutes, fleet battery Wh)
Value = tuple[float, float, float]


class OraclePolicy:
    """Chooses by rollouts of the base allocators in forks of the true plant (see the module).

    ``bases``: allocator names (or built policies) used both to propose candidates and to roll
    the forks forward; ``k``: how many of each base's best actions are candidates;
    ``horizon_s``: the rollout window in simulated seconds; ``tau_s``: if given, completions
    count ``exp(-(t_done - t) / tau_s)`` instead of 1 (a discount); ``work_conserving`` /
    ``charge_below_frac``: the action rule of the candidates (as in the learned allocators).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        bases: str | Sequence[str | Policy] = OracleParams.bases,
        k: int = OracleParams.k,
        horizon_s: float = OracleParams.horizon_s,
        tau_s: float | None = OracleParams.tau_s,
        work_conserving: bool = OracleParams.work_conserving,
        charge_below_frac: float | None = OracleParams.charge_below_frac,
    ):
        if isinstance(bases, str):  # "nearest,greedy", as --policy-set bases=... gives
            bases = [b.strip() for b in bases.split(",") if b.strip()]
        if tau_s is not None and not tau_s > 0:
            raise ValueError(f"tau_s: {tau_s} must be positive (or None: no discount)")
        self.tau_s = tau_s
        if k < 1:
            raise ValueError(f"k: {k} must be at least 1")
        if not horizon_s > 0:
            raise ValueError(f"horizon_s: {horizon_s} must be positive")
        if not bases:
            raise ValueError("bases: need at least one base allocator")
        self.k, self.horizon_s = int(k), float(horizon_s)
        self.work_conserving = work_conserving
        self.charge_below_frac = charge_below_frac
        self._specs = tuple(bases)
        self._bases: list[Policy] = []
        self._seed = 0
        self.forks = 0  # rollouts run so far (for the cost figures)
        if scenario is not None:
            self._build(scenario)

    def _build(self, scenario: Scenario) -> None:
        self._bases = [make_policy(p, scenario) if isinstance(p, str) else p for p in self._specs]

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self._seed = int(seed)
        for p in self._bases:
            p.reset(self._seed)

    def candidates(self, decision: Decision) -> list[int]:
        """The union of each base's top ``k`` valid actions, in the first base's order."""
        if not self._bases:
            self._build(decision.sim.scenario)
            self.reset(self._seed)
        mask = (
            decision.conserving_mask(self.charge_below_frac)
            if self.work_conserving
            else decision.mask
        )
        chosen: list[int] = []
        for base in self._bases:
            for a in ranked_actions(base, decision, mask)[: self.k]:
                if a not in chosen:
                    chosen.append(a)
        return chosen

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        chosen = self.candidates(decision)
        if len(chosen) == 1:
            return chosen[0]
        values = self.values(decision, chosen)
        return max(chosen, key=lambda a: (values[a], -chosen.index(a)))

    def values(self, decision: Decision, actions: Sequence[int]) -> dict[int, Value]:
        """Each action's value: the best over the bases of its branch's value."""
        return {a: max(self._branch(decision, a, b) for b in self._bases) for a in actions}

    def _branch(self, decision: Decision, action: int, base: Policy) -> Value:
        plant = decision.sim  # a read-only view; its fork is a plant of its own
        # the true future: arrivals and faults as in the plant, its streams' states copied
        recorder = Recorder(keep=False, digest=False)
        done: list[float] = []
        if self.tau_s is not None:
            recorder.listen(
                lambda ev: (
                    done.append(ev.t) if isinstance(ev, InspectEnd) and ev.completed else None
                )
            )
        fork = plant.fork(recorder=recorder)
        before = fork.queue_state()
        done_before = fork.completed
        mine = fork.build_decision(fork.robots[decision.robot], preemptive=decision.preemptive)
        fork.answer(mine, action)
        base.reset(self._seed)
        fork.advance(decision.t + self.horizon_s, base)
        self.forks += 1
        after = fork.queue_state()
        battery = sum(fork.battery_now(r) for r in fork.robots)
        if self.tau_s is None:
            completed: float = fork.completed - done_before
        else:
            completed = sum(math.exp(-(t - decision.t) / self.tau_s) for t in done)
        return (
            completed,
            -(after.backlog_min - before.backlog_min),
            battery,
        )
