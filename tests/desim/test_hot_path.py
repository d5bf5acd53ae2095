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
