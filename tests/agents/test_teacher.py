"""The online ``twin-rollout`` (agents/teacher.py): the oracle's look-ahead over sampled
futures. Registered with checked parameters, deterministic, never acts on the plant through its
forks, and blind to the plant's true future (the oracle is not)."""

from __future__ import annotations

import pytest

import agents.registry  # noqa: F401 - registers the allocators of agents
from agents.oracle import OraclePolicy
from agents.teacher import TwinRolloutPolicy
from desim.errors import PolicyError
from desim.policy import make_policy
from desim.rng import stream
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from tests.agents.test_oracle import _Recording, _Replay, _run


def _short(slots: int):
    return with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": slots})


def test_twin_rollout_is_registered_and_rejects_bad_parameters():
    sc = _short(10)
    policy = make_policy("twin-rollout", sc, futures="2", horizon_s="900")
    assert isinstance(policy, TwinRolloutPolicy)
    assert (policy.futures, policy.horizon_s, policy.k) == (2, 900.0, 2)
    with pytest.raises(ValueError, match="futures"):
        TwinRolloutPolicy(sc, futures=0)
    with pytest.raises(PolicyError, match="futures"):
        make_policy("twin-rollout", sc, futures="0")
    with pytest.raises(ValueError, match="k"):
        TwinRolloutPolicy(sc, k=0)


def test_twin_rollout_forks_do_not_touch_the_plant_and_it_is_deterministic():
    sc = _short(20)
    rec = _Recording(TwinRolloutPolicy(sc, horizon_s=600.0, futures=2))
    first = _run(sc, rec, 3)
    assert rec.policy.forks > 0
    assert _run(sc, _Replay(rec.actions), 3).recorder.digest() == first.recorder.digest()
    again = _run(sc, TwinRolloutPolicy(sc, horizon_s=600.0, futures=2), 3)
    assert again.recorder.digest() == first.recorder.digest()


def _a_decision_with_a_choice(sim: Simulation, policy, until: float):
    """Run ``sim`` under nearest to its first decision after ``until`` where ``policy`` has more
    than one candidate."""
    nearest = make_policy("nearest", sim.scenario)
    nearest.reset(0)
    while (d := sim.run_until_decision(sim.horizon_s)) is not None:
        if d.t >= until and len(policy.candidates(d)) > 1:
            return d
        sim.answer(d, nearest.act(d))
    raise AssertionError("no decision with a choice")


def test_twin_rollout_does_not_see_the_plants_future_and_the_oracle_does():
    """Two plants in the same state with different true futures (arrivals and noise redrawn in
    the second): the twin's values of the candidates are the same on both, the oracle's not."""
    sc = _short(120)
    twin = TwinRolloutPolicy(sc, horizon_s=1800.0, futures=2)
    oracle = OraclePolicy(sc, horizon_s=1800.0)
    twin.reset(5)
    oracle.reset(5)
    plant = Simulation(sc, seed=5)
    d = _a_decision_with_a_choice(plant, twin, until=1200.0)
    other = plant.fork()
    other.resample_arrivals(987)
    other.rng["noise"] = stream(987, "noise")
    d2 = other.build_decision(other.robots[d.robot], preemptive=d.preemptive)
    actions = twin.candidates(d)
    assert twin.candidates(d2) == actions
    assert twin.values(d, actions) == twin.values(d2, actions)
    assert oracle.values(d, actions) != oracle.values(d2, actions)


def test_twin_rollout_on_the_true_future_is_the_oracle():
    """With the plant's own arrivals and noise in its forks and one future, the twin's
    look-ahead is the clairvoyant oracle exactly (same trace): the two differ only in what
    their forks know."""
    sc = _short(25)
    clairvoyant = TwinRolloutPolicy(
        sc, horizon_s=600.0, futures=1, z=0.0, true_arrivals=True, true_noise=True
    )
    first = _run(sc, clairvoyant, 7)
    assert clairvoyant.forks > 0
    assert (
        first.recorder.digest() == _run(sc, OraclePolicy(sc, horizon_s=600.0), 7).recorder.digest()
    )


def test_the_gate_keeps_the_first_choice_unless_another_is_clearly_better():
    """z > 0: a candidate other than the first base's wins only by more than z standard errors
    of its paired per-future gain; an impossible z leaves the base (nearest) itself."""
    sc = _short(25)
    gated = TwinRolloutPolicy(sc, horizon_s=600.0, futures=3, z=1e9)
    assert (
        _run(sc, gated, 7).recorder.digest()
        == _run(sc, make_policy("nearest", sc), 7).recorder.digest()
    )
    assert gated.forks > 0
    policy = TwinRolloutPolicy(sc, futures=3, z=2.0)
    per = {0: [(5.0, 0, 0), (5.0, 0, 0), (5.0, 0, 0)], 1: [(6.0, 0, 0), (7.0, 0, 0), (5.0, 0, 0)]}
    assert policy._gated([0, 1], per) == 0  # mean gain 1, SE 0.58: 1.7 SE, below 2
    per[1] = [(6.0, 0, 0), (7.0, 0, 0), (6.0, 0, 0)]
    assert policy._gated([0, 1], per) == 1  # mean gain 1.33, SE 0.33: 4 SE
