"""Lyapunov drift-plus-penalty terms of the reward (MODEL.md section 7, docs/ARCHITECTURE.md habit 9).

Pure functions of two queue snapshots (:class:`desim.queues.QueueState`); no torch, no SimPy.
With theta(t) = (Q_1..Q_K, B, D) and priority weights w_k:

    L(theta) = 1/2 * (sum_k w_k Q_k^2 + w_B B^2 + D^2)
    C[t, t') = alpha * E[t, t') + beta * phi * F[t, t')      (F: task-minutes in the system)
    r        = -(L(theta(t')) - L(theta(t)) + V * C[t, t')) / R

and, for the ablations without Lyapunov shaping, r_cost = -V * C / R.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

from desim.queues import QueueState
from desim.scenario import LyapunovSpec

__all__ = ["RewardTerms", "interval_cost", "lyapunov_value", "reward_terms"]


def lyapunov_value(state: QueueState, weights: Sequence[float], backlog_weight: float) -> float:
    """L(theta) of a queue snapshot."""
    if len(weights) != len(state.q):
        raise ValueError(f"{len(weights)} priority weights for {len(state.q)} queue levels")
    q_part = sum(w * q * q for w, q in zip(weights, state.q, strict=True))
    return 0.5 * (q_part + backlog_weight * state.backlog**2 + state.energy_deficit**2)


def interval_cost(
    before: QueueState, after: QueueState, spec: LyapunovSpec
) -> tuple[float, float, float]:
    """(cost C, energy Wh, task-minutes) over [before.t, after.t)."""
    energy = after.energy_wh - before.energy_wh
    flow_min = after.backlog_min - before.backlog_min
    cost = spec.w_energy * energy + spec.w_time * spec.time_weight_wh_per_min * flow_min
    return cost, energy, flow_min


@dataclass(frozen=True)
class RewardTerms:
    """Every term of one step's reward, for ``info`` (a run can be read term by term)."""

    lyapunov_before: float
    lyapunov_after: float
    drift: float
    energy_wh: float
    flow_min: float
    cost: float
    penalty: float
    reward_lyapunov: float
    reward_cost: float

    def as_info(self) -> dict[str, float]:
        """The terms as a plain dict for the step's ``info``."""
        # the fields are floats, so a shallow dict is asdict's result; asdict's recursive
        # deep copy cost 48 us an env step (8 % of a training step in one process)
        return {name: getattr(self, name) for name in _TERM_NAMES}


_TERM_NAMES = tuple(f.name for f in fields(RewardTerms))


def reward_terms(before: QueueState, after: QueueState, spec: LyapunovSpec) -> RewardTerms:
    """All reward terms between two snapshots; ``reward_lyapunov`` is MODEL.md's r_k."""
    l0 = lyapunov_value(before, spec.priority_weights, spec.backlog_weight)
    l1 = lyapunov_value(after, spec.priority_weights, spec.backlog_weight)
    cost, energy, flow = interval_cost(before, after, spec)
    drift = l1 - l0
    penalty = spec.v * cost
    return RewardTerms(
        lyapunov_before=l0,
        lyapunov_after=l1,
        drift=drift,
        energy_wh=energy,
        flow_min=flow,
        cost=cost,
        penalty=penalty,
        reward_lyapunov=-(drift + penalty) / spec.reward_scale,
        reward_cost=-penalty / spec.reward_scale,
    )
