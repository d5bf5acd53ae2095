"""Lyapunov terms: pure, and the properties MODEL.md section 7 implies."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.lyapunov import interval_cost, lyapunov_value, reward_terms
from desim.queues import QueueState
from desim.scenario import LyapunovSpec

SPEC = LyapunovSpec(reward_scale=10.0)


def qs(t=0.0, q=(0, 0, 0), b=0, d=0.0, e=0.0, f=0.0):
    return QueueState(t, tuple(q), b, d, e, f)


def test_value_by_hand():
    s = qs(q=(1, 2, 3), b=6, d=2.0)
    # 1/2 (1*1 + 2*4 + 4*9 + 36 + 4) = 42.5
    assert lyapunov_value(s, [1.0, 2.0, 4.0], 1.0) == pytest.approx(42.5)
    with pytest.raises(ValueError, match="2 priority weights for 3"):
        lyapunov_value(s, [1.0, 2.0], 1.0)


states = st.builds(
    qs,
    t=st.floats(0, 1e4),
    q=st.tuples(*(st.integers(0, 30),) * 3),
    b=st.integers(0, 90),
    d=st.floats(0, 200),
    e=st.floats(0, 1e4),
    f=st.floats(0, 1e4),
)


@settings(max_examples=200, derandomize=True)
@given(states)
def test_zero_drift_for_equal_snapshots(s):
    terms = reward_terms(s, s, SPEC)
    assert terms.drift == 0.0 and terms.cost == 0.0 and terms.reward_lyapunov == 0.0


@settings(max_examples=200, derandomize=True)
@given(states, st.integers(0, 2), st.integers(1, 5))
def test_drift_sign_follows_the_queues(s, level, more):
    q = list(s.q)
    q[level] += more
    bigger = qs(s.t, q, s.backlog + more, s.energy_deficit, s.energy_wh, s.backlog_min)
    assert reward_terms(s, bigger, SPEC).drift > 0
    assert reward_terms(bigger, s, SPEC).drift < 0


@settings(max_examples=200, derandomize=True)
@given(states, states)
def test_terms_sum_to_the_reward_and_v0_leaves_only_drift(a, b):
    after = qs(a.t + 1, b.q, b.backlog, b.energy_deficit, a.energy_wh + 3.0, a.backlog_min + 2.0)
    t = reward_terms(a, after, SPEC)
    assert t.reward_lyapunov == pytest.approx(-(t.drift + t.penalty) / SPEC.reward_scale)
    assert t.drift == pytest.approx(t.lyapunov_after - t.lyapunov_before)
    assert t.cost == pytest.approx(
        SPEC.w_energy * 3.0 + SPEC.w_time * SPEC.time_weight_wh_per_min * 2.0
    )
    zero_v = reward_terms(a, after, LyapunovSpec(v=0.0, reward_scale=10.0))
    assert zero_v.penalty == 0.0 and zero_v.reward_lyapunov == pytest.approx(-t.drift / 10.0)
    assert zero_v.reward_cost == 0.0


def test_interval_cost_is_energy_and_flow():
    cost, energy, flow = interval_cost(qs(e=10.0, f=5.0), qs(t=60.0, e=14.0, f=8.0), SPEC)
    assert (energy, flow) == (4.0, 3.0) and cost == pytest.approx(0.5 * 4.0 + 0.5 * 3.0)
