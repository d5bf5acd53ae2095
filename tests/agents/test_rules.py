"""The spatial teacher rules (agents/rules.py): the cluster teacher reproduced, coordination
with the fleet, alarms by rank, a charge threshold; deterministic and within the mask."""

from __future__ import annotations

import numpy as np
import pytest

import agents.registry  # noqa: F401 - registers the allocators
from agents.generalist import ClusterTeacher, _teacher
from agents.rules import SpatialRule
from desim.errors import PolicyError
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import Recorder

VARIANTS = (
    {},
    {"beta": 0.1, "neighbours": 2},
    {"coord": "skip"},
    {"coord": "skip", "slack_s": 30.0, "busy": False},
    {"coord": "match"},
    {"alarm_rank": 1},
    {"charge_frac": 0.35},
    {"charge_frac": 0.35, "dock_free": True},
)


def _scenario(slots: int = 120, robots: int = 4):
    sc = load_scenario("gas_station_heavy")
    return with_overrides(
        sc,
        **{
            "horizon.horizon_slots": slots,
            "robots.count": robots,
            "tasks.routine_rate_per_min": sc.tasks.routine_rate_per_min * robots / 4,
        },
    )


class _Checked:
    """Runs ``policy`` and records every decision's action, checking it against the mask."""

    def __init__(self, policy):
        self.policy, self.actions, self.preemptive_waits = policy, [], 0

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def act(self, decision) -> int:
        a = int(self.policy.act(decision))
        assert decision.mask[a], (a, decision.mask)
        self.preemptive_waits += int(decision.preemptive and a == decision.wait_action)
        self.actions.append(a)
        return a


def _run(policy, seed: int, sc):
    checked = _Checked(policy)
    sim = Simulation(sc, seed=seed, recorder=Recorder(digest=True))
    checked.reset(seed)
    sim.run(checked)
    return checked, sim


@pytest.mark.parametrize(
    "params", VARIANTS, ids=lambda p: ",".join(map(str, p.items())) or "default"
)
def test_each_rule_is_deterministic_and_within_the_mask(params):
    sc = _scenario(robots=6)
    first, sim1 = _run(make_policy("spatial", sc, **params), 3, sc)
    again, sim2 = _run(make_policy("spatial", sc, **params), 3, sc)
    assert first.actions == again.actions and len(first.actions) > 50
    assert sim1.recorder.digest() == sim2.recorder.digest()  # one seed, one trace


class _ReferenceCluster:
    """The cluster rule written out on its own (the generalist's first teacher, as it was
    trained with), so that the spatial rule's defaults are checked against an independent
    implementation, not against themselves."""

    def __init__(self, beta: float = 0.3):
        self.beta, self.tables = beta, None

    def reset(self, seed: int) -> None:
        pass

    def act(self, decision) -> int:
        from agents.assignment import station_tables
        from desim.policy import task_or_idle

        cands = decision.candidates
        valid = [i for i in range(len(cands)) if decision.mask[i]]
        if not valid:
            return task_or_idle(decision, None)
        self.tables = station_tables(decision.sim.station, self.tables)
        points = np.array([c.point for c in cands], dtype=np.intp)
        between = self.tables.point_m[np.ix_(points, points)].copy()
        np.fill_diagonal(between, np.inf)
        near = between.min(axis=1) if len(cands) > 1 else np.zeros(1)
        near = np.where(np.isfinite(near), near, 0.0)
        return min(
            valid,
            key=lambda i: (-int(cands[i].emergent), cands[i].distance_m + self.beta * near[i], i),
        )


def test_the_default_is_the_cluster_teacher_exactly():
    sc = _scenario()
    rule, _ = _run(make_policy("spatial", sc), 5, sc)
    cluster, _ = _run(ClusterTeacher(sc), 5, sc)
    reference, _ = _run(_ReferenceCluster(), 5, sc)
    assert rule.actions == cluster.actions == reference.actions
    nearest, _ = _run(make_policy("nearest", sc), 5, sc)
    assert nearest.actions != cluster.actions  # the comparison can fail
    zero, _ = _run(SpatialRule(sc, beta=0.0), 5, sc)
    assert zero.actions == nearest.actions  # beta 0 and no coordination: nearest


def test_coordination_changes_choices_and_a_charge_threshold_charges_earlier():
    sc = _scenario(slots=300)
    base, _ = _run(make_policy("spatial", sc), 7, sc)
    for params in ({"coord": "skip"}, {"coord": "match"}):
        other, _ = _run(make_policy("spatial", sc, **params), 7, sc)
        assert other.actions != base.actions, params
    _, plain = _run(make_policy("spatial", sc), 7, sc)
    _, early = _run(make_policy("spatial", sc, charge_frac=0.5), 7, sc)
    assert early.metrics().charges > plain.metrics().charges


def test_a_dock_free_charge_threshold_charges_early_only_while_a_dock_is_free():
    # 12 robots for the yard's 4 docks: an early charge may find them all taken
    from agents.rules import _at_docks

    sc = _scenario(slots=300, robots=12)
    rule = make_policy("spatial", sc, charge_frac=0.5, dock_free=True)
    plain = make_policy("spatial", sc, charge_frac=0.5)
    seen = {"early": 0, "refused": 0}

    class Spy:
        def reset(self, seed):
            rule.reset(seed)

        def act(self, decision):
            a = int(rule.act(decision))
            valid = [i for i in range(len(decision.candidates)) if decision.mask[i]]
            if valid and a == decision.charge_action:  # early: beside valid work
                seen["early"] += 1
                assert _at_docks(decision.sim) < len(decision.sim.station.docks)
            elif valid and int(plain.act(decision)) == decision.charge_action:
                seen["refused"] += 1  # the plain threshold would have charged here
            return a

    _run(Spy(), 7, sc)
    assert seen["early"] > 0 and seen["refused"] > 0, seen


def test_an_alarm_rank_lets_a_busy_robot_carry_on_when_another_is_nearer():
    # many alarms (0.5 / min): some are reached sooner by another robot than the one asked
    sc = with_overrides(_scenario(slots=200, robots=8), **{"tasks.emergent.rate_per_min": 0.5})
    ranked, _ = _run(make_policy("spatial", sc, alarm_rank=1), 3, sc)
    always, _ = _run(make_policy("spatial", sc), 3, sc)
    assert ranked.preemptive_waits > 0 and always.preemptive_waits == 0
    assert ranked.actions != always.actions


@pytest.mark.parametrize(
    ("params", "says"),
    [
        ({"coord": "all"}, "coord"),
        ({"neighbours": "0"}, "neighbours"),
        ({"charge_frac": 2}, "charge_frac"),
    ],
)
def test_a_bad_parameter_names_itself(params, says):
    with pytest.raises(PolicyError, match=says):
        make_policy("spatial", _scenario(), **params)


def test_cluster_charge_is_the_cluster_rule_that_charges_below_a_fifth_of_its_battery():
    sc = _scenario(slots=300)
    rule = make_policy("cluster-charge", sc)
    assert rule.params.charge_frac == 0.2 and rule.params.beta == 0.3
    checked, sim = _run(rule, 4, sc)
    again, _ = _run(make_policy("cluster-charge", sc), 4, sc)
    assert checked.actions == again.actions
    cluster, _ = _run(ClusterTeacher(sc), 4, sc)
    assert checked.actions != cluster.actions  # it charges where the cluster rule works on


def test_the_generalist_takes_a_registered_rule_with_parameters_as_teacher():
    sc = _scenario()
    teacher = _teacher("spatial:coord=skip,beta=0.2", sc)
    assert teacher.params.coord == "skip" and teacher.params.beta == 0.2
    with pytest.raises(PolicyError, match="no parameter"):
        _teacher("spatial:gamma=1", sc)


def test_the_screen_refuses_held_out_seeds_and_resumes(tmp_path, capsys):
    from tools.teacher_screen import main

    out = tmp_path / "s.jsonl"
    assert main(["--seeds", "93005", "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith("error: --seeds: 93005")
    args = ["--cond", "gas_station_heavy:20:2", "--seeds", "500-501", "--out", str(out)]
    args += ["--spec", "nearest", "--spec", "cluster", "--spec", "spatial:charge_frac=0.5"]
    assert main(args) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 6
    assert main(args) == 0 and out.read_text().splitlines() == lines  # nothing run again
    assert main(["--report", str(out)]) == 0
    table = capsys.readouterr().out
    assert "| gas_station_heavy T=20 M=2 | `cluster` | 2 |" in table
