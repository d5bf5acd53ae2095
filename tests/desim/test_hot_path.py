"""Shortcuts of the plant's hot path give what they replace (same draws, same states)."""

from __future__ import annotations

import numpy as np
import pytest

from desim.rng import stream
from desim.scenario import load_scenario
from desim.sim import Simulation, point_cdf


@pytest.mark.parametrize("name", ["gas_station", "gas_station_complex", "pathfinding"])
def test_point_draws_are_generator_choice_draws(name):
    sim = Simulation(load_scenario(name), seed=1)
    p = sim._point_p
    cdf = point_cdf(p)
    for seed in range(5):
        a, b = stream(seed, "routine"), stream(seed, "routine")
        for _ in range(400):
            want = int(a.choice(len(p), p=p))
            assert int(cdf.searchsorted(b.random(), side="right")) == want
        assert a.bit_generator.state == b.bit_generator.state


def test_point_draws_with_uneven_weights_of_a_thousand_points():
    w = np.random.default_rng(3).uniform(0.5, 2.0, 1000).tolist()
    p = [x / sum(w) for x in w]
    cdf = point_cdf(p)
    a, b = np.random.default_rng(9), np.random.default_rng(9)
    draws = [int(a.choice(1000, p=p)) for _ in range(3000)]
    assert [int(cdf.searchsorted(b.random(), side="right")) for _ in range(3000)] == draws
    assert a.bit_generator.state == b.bit_generator.state


def test_the_plants_cheaper_draws_are_the_draws_they_replace():
    """standard_exponential() * scale is exponential(scale), two standard_normal() are
    normal(0, 1, size=2), standard_normal() is normal(), integers(1) draws nothing, and
    bisect on the cdf as a list is searchsorted on it: the same values, the same states."""
    from bisect import bisect_right

    cdf = point_cdf([0.1, 0.2, 0.3, 0.4])
    cdf_list = cdf.tolist()
    for seed in range(4):
        a, b = stream(seed, "noise"), stream(seed, "noise")
        for _ in range(300):
            assert a.exponential(171.4) == b.standard_exponential() * 171.4
            pair = a.normal(0.0, 1.0, size=2)
            assert (float(pair[0]), float(pair[1])) == (b.standard_normal(), b.standard_normal())
            assert float(a.normal()) == b.standard_normal()
            assert int(a.integers(1)) == 0
            u = a.random()
            assert int(cdf.searchsorted(u, side="right")) == bisect_right(cdf_list, b.random())
        assert a.bit_generator.state == b.bit_generator.state


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("gas_station", {"faults.mtbf_s": 3600.0}),  # failures and repairs
        ("gas_station_heavy", {}),  # preemptions, a queue that rarely empties
        ("pathfinding_heavy", {"horizon.horizon_slots": 360}),  # a MovingAI map
    ],
)
def test_the_idle_hint_is_off_only_while_no_robot_is_idle(name, overrides):
    """``Simulation.maybe_idle`` lets the decision check skip its scan of the robots: it
    may be False only while no robot is idle (else a decision would be missed)."""
    from desim.policy import make_policy
    from desim.records import Status
    from desim.scenario import with_overrides

    sc = with_overrides(load_scenario(name), **overrides)
    sim = Simulation(sc, seed=2)
    policy = make_policy("greedy", sc)
    policy.reset(2)
    step, skipped = sim.env.step, [0]

    def checked_step() -> None:
        if not sim.maybe_idle:
            assert Status.IDLE not in [r.status for r in sim.robots], sim.env.now
            skipped[0] += 1
        step()

    sim.env.step = checked_step  # type: ignore[method-assign]
    sim.run(policy)
    assert skipped[0] > 0  # the hint was off at some steps: the check ran
    assert sim.decisions > 0
