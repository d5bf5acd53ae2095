"""The allocators of issue 6 on the plant: masks respected, runs repeat, obvious choices made.

Every allocator answers every decision of runs on ``tiny`` and on small variants of
``gas_station`` (random seeds, fleet sizes, loads, preemption, low batteries, faults) with an
action the mask allows (the plant raises PolicyError otherwise); the same seed gives the same
trace digest; and a hand-made decision whose best answer is plain (one robot, two tasks, the
later one much closer) gets that answer.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from desim.cli import main as cli_main
from desim.decision import Decision
from desim.policy import available_policies, make_policy
from desim.scenario import Scenario, load_scenario, with_overrides
from desim.sim import Simulation
from tests.desim.helpers import layout_scenario

ROOT = Path(__file__).parents[2]
ALLOCATORS = ("ly", "pso", "ga", "aco", "auction", "matching", "patrol", "routing")
PLANNERS = ("greedy", "matching", "auction", "routing", "pso", "ga", "aco")

TWO_POINTS = """\
; one dock, a point 1 m from it and a point 8 m from it, along one corridor
###########
#Dp......p#
##V######V#
###########
"""


def two_points(tmp_path: Path) -> Scenario:
    """One robot at the dock; point 0 is 1 m away, point 1 is 8 m away; no arrivals, no noise."""
    return layout_scenario(tmp_path, "two_points", TWO_POINTS)


def checked_run(scenario: Scenario, name: str, seed: int) -> Simulation:
    """Run to the horizon, checking every answer against its decision's mask."""
    sim = Simulation(scenario, seed=seed)
    policy = make_policy(name, scenario)
    policy.reset(seed)
    while (d := sim.run_until_decision()) is not None:
        action = policy.act(d)
        assert isinstance(action, int), (name, type(action))
        assert 0 <= action < d.n_actions and d.mask[action], (name, action, d.mask)
        sim.answer(d, action)
    return sim


def test_every_allocator_is_registered_with_a_description():
    infos = available_policies()
    for name in ALLOCATORS:
        assert name in infos, name
        assert infos[name].description and "failed to load" not in infos[name].description


@st.composite
def small_scenarios(draw) -> tuple[Scenario, int]:
    base = draw(st.sampled_from(["tiny", "gas_station"]))
    sc = load_scenario(base)
    updates = {
        "horizon.horizon_slots": draw(st.integers(10, 25 if base == "gas_station" else 20)),
        "robots.count": draw(st.integers(1, 5)),
        "tasks.routine_rate_per_min": draw(st.sampled_from([0.3, 0.8, 1.5])),
        "tasks.preempt": draw(st.booleans()),
        "tasks.candidates": draw(st.integers(1, 8)),
        "robots.initial_battery_frac": draw(st.sampled_from([1.0, 0.5, 0.25])),
        "faults.mtbf_s": draw(st.sampled_from([None, 600.0])),
        "tasks.emergent.rate_per_min": draw(st.sampled_from([0.05, 0.3])),
    }
    return with_overrides(sc, **updates), draw(st.integers(0, 10_000))


@pytest.mark.parametrize("name", ALLOCATORS)
@settings(
    max_examples=6,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(case=small_scenarios())
def test_never_a_masked_action(name, case):
    scenario, seed = case
    checked_run(scenario, name, seed)


@pytest.mark.parametrize("name", ALLOCATORS)
def test_same_seed_same_trace(name):
    sc = with_overrides(
        load_scenario("gas_station"),
        **{"horizon.horizon_slots": 40, "tasks.routine_rate_per_min": 0.6},
    )
    a, b = (checked_run(sc, name, 3).recorder.digest() for _ in range(2))
    assert a == b


@pytest.mark.parametrize("name", ("pso", "ga", "aco"))
def test_searches_depend_on_their_seed_only_through_reset(name):
    """A policy object reused after reset(seed) repeats a fresh one exactly."""
    sc = with_overrides(
        load_scenario("gas_station"),
        **{"horizon.horizon_slots": 40, "tasks.routine_rate_per_min": 0.8},
    )
    policy = make_policy(name, sc)
    digests = []
    for _ in range(2):
        policy.reset(11)
        sim = Simulation(sc, seed=4)
        sim.run(policy)
        digests.append(sim.recorder.digest())
    assert digests[0] == digests[1]


def _two_task_decision(tmp_path: Path) -> Decision:
    sim = Simulation(two_points(tmp_path), seed=0)
    sim.add_task(1, "gauge_reading")  # far, arrives first: candidate 0
    sim.add_task(0, "gauge_reading")  # near: candidate 1
    d = sim.run_until_decision()
    assert d is not None and d.robot == 0
    assert [c.distance_m for c in d.candidates] == [8.0, 1.0]
    assert d.mask[0] and d.mask[1]
    return d


@pytest.mark.parametrize("name", PLANNERS)
def test_obvious_choice_the_nearer_task(tmp_path, name):
    d = _two_task_decision(tmp_path)
    policy = make_policy(name, d.sim.scenario)
    policy.reset(0)
    assert policy.act(d) == 1


@pytest.mark.parametrize("name", ALLOCATORS)
def test_act_leaves_the_plant_untouched(tmp_path, name):
    """Policies treat ``decision.sim`` as read-only: its snapshot is the same afterwards."""
    sc = with_overrides(
        load_scenario("gas_station"),
        **{"horizon.horizon_slots": 30, "tasks.routine_rate_per_min": 1.0},
    )
    sim = Simulation(sc, seed=2)
    policy = make_policy(name, sc)
    policy.reset(2)
    for _ in range(12):
        d = sim.run_until_decision()
        if d is None:
            break
        before = sim.snapshot()
        action = policy.act(d)
        assert sim.snapshot() == before
        sim.answer(d, action)


@pytest.mark.parametrize("name", ALLOCATORS)
def test_cli_runs_every_allocator(name, capsys):
    assert cli_main(["--policy", name, "--scenario", "tiny", "--seed", "1", "--json"]) == 0
    assert f'"policy": "{name}"' in capsys.readouterr().out


def test_cli_list_shows_every_allocator(capsys):
    assert cli_main(["--list"]) == 0
    out = capsys.readouterr().out
    for name in ALLOCATORS:
        assert name in out


@pytest.mark.slow
@pytest.mark.parametrize("name", ALLOCATORS)
@settings(
    max_examples=4,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    base=st.sampled_from(["pathfinding", "gas_station_complex"]),
    robots=st.integers(2, 12),
    rate=st.sampled_from([0.5, 2.0]),
    seed=st.integers(0, 10_000),
)
def test_never_a_masked_action_on_the_larger_maps(name, base, robots, rate, seed):
    sc = with_overrides(
        load_scenario(base),
        **{
            "horizon.horizon_slots": 40,
            "robots.count": robots,
            "tasks.routine_rate_per_min": rate,
            "tasks.preempt": True,
            "robots.initial_battery_frac": 0.3,
        },
    )
    checked_run(sc, name, seed)
