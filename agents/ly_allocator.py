"""The ``ly`` allocator: one-step drift-plus-penalty minimization on forks of the plant (MODEL.md 7 and 11).

For each valid action the allocator forks the running plant (no new arrivals, no faults, a
recorder that keeps nothing), applies the action in the fork, runs the fork ahead and scores
the interval with :func:`agents.lyapunov.reward_terms`; it takes the action of the highest
``reward_lyapunov`` (ties: the lowest action index). No learning; the fork is the twin's
prediction (the plant's estimates, and its own noise streams as they stand).
"""

from __future__ import annotations

from agents.lyapunov import reward_terms
from agents.params import LyapunovParams
from desim.decision import Decision
from desim.policy import Policy, make_policy
from desim.queues import EnergyDeficit, QueueState
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.trace import Recorder
from desim.view import PlantView

__all__ = ["LyapunovPolicy", "queue_state_running"]

_EPS_S = 1e-6  # past the common end: events at that very instant are included


class LyapunovPolicy:
    """Each valid action is tried on a fork and scored by its drift-plus-penalty reward.

    All actions are scored over one common interval [t, t'), as r_k of MODEL.md section 7 is:
    each fork runs from the decision to its next decision epoch at a *later* instant, or for
    ``lookahead_s`` at most, and t' is the earliest of those ends (the forks that ran further
    are run again to t'). Scoring each action over its own interval would favour whatever
    ends its interval soonest ("wait" ends it after ``tasks.wait_s``) since cost accrues with
    time. Epochs of other robots at the very instant of the decision (simultaneous epochs,
    taken in robot-id order) are answered in the fork by ``base`` and do not end the
    interval. With ``until_decision`` False every fork runs the full ``lookahead_s``, every
    decision in it answered by ``base`` (a rollout). Energy of activities still running at
    either end is counted pro rata (``count_running``), since the plant accounts an
    activity's energy only when it ends.

    With ``work_conserving`` (the default) "wait" is not among the actions tried while some
    task is valid (:meth:`desim.decision.Decision.conserving_mask`, the rule of greedy and of
    the learned allocators): one step of drift-plus-penalty otherwise prefers idling, whose
    energy saving shows within the interval while the backlog it costs shows only later (it
    waited at 75 % of its decisions and completed fewer tasks than random). The learned
    allocators' charge rule comes with it: "charge" is not tried beside valid work while the
    battery is at ``charge_below_frac`` of its capacity or more (without it ``ly`` drove to the
    dock beside valid work: 264-724 Wh charged where greedy charged none, 12.5 points of
    completion lost under load).

    Parameters (defaults): ``lookahead_s`` 300.0, ``until_decision`` True, ``base`` "greedy",
    ``count_running`` True, ``common_interval`` True (False: each action over its own
    interval, the literal reading, kept for comparison), ``work_conserving`` True,
    ``charge_below_frac`` 0.8 (None: the "wait" rule only).
    """

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        lookahead_s: float = LyapunovParams.lookahead_s,
        until_decision: bool = LyapunovParams.until_decision,
        base: str = LyapunovParams.base,
        count_running: bool = LyapunovParams.count_running,
        common_interval: bool = LyapunovParams.common_interval,
        work_conserving: bool = LyapunovParams.work_conserving,
        charge_below_frac: float | None = LyapunovParams.charge_below_frac,
    ):
        self.lookahead_s = lookahead_s
        self.until_decision = until_decision
        self.count_running = count_running
        self.common_interval = common_interval
        self.work_conserving = work_conserving
        self.charge_below_frac = charge_below_frac
        self._base_name = base
        self._base: Policy | None = make_policy(base, scenario) if scenario is not None else None
        self._seed = 0

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self._seed = seed

    def _base_for(self, sim: Simulation | PlantView) -> Policy:
        if self._base is None:
            self._base = make_policy(self._base_name, sim.scenario)
        self._base.reset(self._seed)
        return self._base

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        mask = decision.conserving_mask(self.charge_below_frac) if self.work_conserving else None
        valid = decision.valid_actions(mask)
        if len(valid) == 1:
            return valid[0]
        rewards = self.rewards(decision, valid)
        return min(valid, key=lambda a: (-rewards[a], a))

    def rewards(self, decision: Decision, actions: list[int]) -> dict[int, float]:
        """``reward_lyapunov`` of each action over one common interval (see the class)."""
        horizon = decision.t + self.lookahead_s
        runs = {a: self._run(decision, a, horizon, self.until_decision) for a in actions}
        end = min(fork.now for fork, _ in runs.values())
        if not self.common_interval:
            end = horizon
        spec = decision.sim.scenario.lyapunov
        out: dict[int, float] = {}
        for a, (fork, before) in runs.items():
            if fork.now > end + _EPS_S:  # ran past the common end: run it again to there
                fork, before = self._run(decision, a, end + _EPS_S, False)
            out[a] = reward_terms(before, self._state(fork), spec).reward_lyapunov
        return out

    def _run(
        self, decision: Decision, action: int, until: float, stop: bool
    ) -> tuple[Simulation, QueueState]:
        """A fork with ``action`` applied, run to ``until`` (or, with ``stop``, to its first
        decision epoch after the decision's instant); returns (fork, state before)."""
        sim = decision.sim
        fork = sim.fork(recorder=Recorder(keep=False, digest=False), arrivals=False, faults=False)
        base = self._base_for(sim)
        before = self._state(fork)
        mine = fork.build_decision(fork.robots[decision.robot], preemptive=decision.preemptive)
        fork.answer(mine, action)
        t0 = fork.now
        while (d := fork.run_until_decision(until)) is not None:
            if stop and fork.now > t0:
                break
            fork.answer(d, base.act(d))
        return fork, before

    def _state(self, sim: Simulation) -> QueueState:
        return queue_state_running(sim) if self.count_running else sim.queue_state()


def queue_state_running(sim: Simulation) -> QueueState:
    """The plant's queue state with the energy of the activities still running added pro rata
    to the energy total and to the deficit D (the plant accounts an activity's energy only
    when it ends; a what-if interval that ends mid-activity would otherwise miss it)."""
    state = sim.queue_state()
    # charging robots gain energy: max(., 0) leaves them out
    running = sum(max(r.battery_wh - sim.battery_now(r), 0.0) for r in sim.robots)
    deficit = EnergyDeficit(sim.deficit.budget, sim.deficit.slot_s)
    deficit.restore(sim.deficit.state())
    deficit.add(state.t, running)
    return QueueState(
        state.t,
        state.q,
        state.backlog,
        deficit.value(state.t),
        state.energy_wh + running,
        state.backlog_min,
    )
