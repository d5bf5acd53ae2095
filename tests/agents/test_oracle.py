"""The clairvoyant ``oracle`` (agents/oracle.py): deterministic, never acts on the plant through
its forks, and at least as good as nearest where it has room to be."""

from __future__ import annotations

import pytest

import agents.registry  # noqa: F401 - registers the allocators of agents
from agents.oracle import OraclePolicy
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation


def _short(slots: int):
    return with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": slots})


class _Recording:
    """Wraps a policy and keeps its answers in order."""

    def __init__(self, policy):
        self.policy, self.actions = policy, []

    def reset(self, seed):
        self.policy.reset(seed)

    def act(self, decision):
        a = self.policy.act(decision)
        self.actions.append((decision.t, decision.robot, a))
        return a


class _Replay:
    """Answers decisions with a recorded list (and checks that they come in the same order)."""

    def __init__(self, actions):
        self.actions, self.i = list(actions), 0

    def reset(self, seed):
        self.i = 0

    def act(self, decision):
        t, robot, a = self.actions[self.i]
        assert (t, robot) == (decision.t, decision.robot)
        self.i += 1
        return a


def _run(scenario, policy, seed):
    sim = Simulation(scenario, seed=seed)
    policy.reset(seed)
    sim.run(policy)
    return sim


def test_oracle_is_registered_and_rejects_bad_parameters():
    sc = _short(10)
    assert isinstance(make_policy("oracle", sc), OraclePolicy)
    with pytest.raises(ValueError, match="k"):
        OraclePolicy(sc, k=0)
    with pytest.raises(ValueError, match="horizon_s"):
        OraclePolicy(sc, horizon_s=0.0)
    with pytest.raises(ValueError, match="tau_s"):
        OraclePolicy(sc, tau_s=-1.0)
    with pytest.raises(ValueError, match="bases"):
        OraclePolicy(sc, bases=())


def test_oracle_with_one_base_and_k1_is_that_base():
    sc = _short(30)
    oracle = OraclePolicy(sc, bases=("nearest",), k=1)
    a = _run(sc, oracle, 4).recorder.digest()
    assert a == _run(sc, make_policy("nearest", sc), 4).recorder.digest()
    assert oracle.forks == 0


def test_oracle_forks_do_not_touch_the_plant_and_it_is_deterministic():
    """The plant's trace under the oracle is the trace of its chosen actions replayed on a
    fresh plant (so the forks changed nothing else), and the same on a second run."""
    sc = _short(25)
    rec = _Recording(OraclePolicy(sc, horizon_s=600.0))
    first = _run(sc, rec, 7)
    assert rec.policy.forks > 0
    replayed = _run(sc, _Replay(rec.actions), 7)
    assert replayed.recorder.digest() == first.recorder.digest()
    again = _run(sc, OraclePolicy(sc, horizon_s=600.0), 7)
    assert again.recorder.digest() == first.recorder.digest()
    # it did choose differently from its first base somewhere (else the test proves little)
    assert _run(sc, make_policy("nearest", sc), 7).recorder.digest() != first.recorder.digest()


@pytest.mark.slow
def test_oracle_is_at_least_as_good_as_nearest_on_a_heavy_case():
    sc = _short(100)
    for seed in (11, 12, 13):
        near = _run(sc, make_policy("nearest", sc), seed).metrics().completion_pct
        best = _run(sc, make_policy("oracle", sc), seed).metrics().completion_pct
        assert best >= near, (seed, best, near)
