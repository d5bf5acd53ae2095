"""Defect 2 of issue 15: scenario values that validated but crashed or hung the plant are
refused with one ScenarioError naming the field; no loop runs once per slot of a quiet span;
a 'wait' always lets the clock advance; ``--json`` prints strict JSON."""

from __future__ import annotations

import json
import math

import pytest

from desim.cli import finite_json, main
from desim.errors import ScenarioError
from desim.metrics import MetricsFold, RunMetrics
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import IdleEnd, RunEnd, RunStart
from tests.desim.helpers import tiny

BAD = [
    ("energy.budget_wh_per_slot", math.inf, "energy.budget_wh_per_slot"),
    ("energy.budget_wh_per_slot", math.nan, "energy.budget_wh_per_slot"),
    ("station.equipment_weights", {"valve": -1.0}, "station.equipment_weights.valve"),
    ("station.equipment_weights", {"valve": math.nan}, "station.equipment_weights.valve"),
    ("station.equipment_weights", {"valve": 0.0}, "station.equipment_weights.valve"),
    ("station.layout", "x" * 300, "station.layout"),
    ("tasks.routine_rate_per_min", 1e30, "tasks.routine_rate_per_min"),
    ("tasks.emergent.rate_per_min", 1e30, "tasks.emergent.rate_per_min"),
    ("horizon.slot_s", 1e-300, "horizon.slot_s"),
    ("horizon.slot_s", 9.2e18, "horizon.slot_s"),
    ("horizon.horizon_slots", 10**9, "horizon.horizon_slots"),
    ("horizon.horizon_slots", 500_000, "horizon"),
    ("tasks.wait_s", 1e-9, "tasks.wait_s"),
    ("robots.count", True, "robots.count"),
    ("robots.battery_wh", True, "robots.battery_wh"),
    ("robots.speed_mps", 1e30, "robots.speed_mps"),
    ("tasks.candidates", False, "tasks.candidates"),
    ("lyapunov.priority_weights", [1.0, True, 4.0], "lyapunov.priority_weights"),
    ("lyapunov.v", math.inf, "lyapunov.v"),
    ("faults.mtbf_s", 1e-9, "faults.mtbf_s"),
    ("faults.repair_s", 1e-300, "faults.repair_s"),
    ("twin.sync_s", 1e-9, "twin.sync_s"),
    ("name", "x" * 300, "name"),
    ("name", "a\nb", "name"),
    ("seed", True, "seed"),
]


@pytest.mark.parametrize(
    ("field", "value", "named"), BAD, ids=[f"{b[0]}={b[1]!r:.20}" for b in BAD]
)
def test_bad_values_are_one_scenario_error_naming_the_field(field, value, named):
    with pytest.raises(ScenarioError) as err:
        with_overrides(tiny(), **{field: value})
    msg = str(err.value)
    assert f"'{named}'" in msg and "\n" not in msg


def test_many_expected_tasks_are_refused():
    with pytest.raises(ScenarioError, match="tasks expected"):
        with_overrides(
            tiny(),
            **{
                "tasks.routine_rate_per_min": 60.0,
                "horizon.slot_s": 3600,
                "horizon.horizon_slots": 2000,
            },
        )


def test_shipped_scenarios_still_validate():
    from desim.scenario import builtin_names

    for name in builtin_names():  # the heavy and scale ones too
        load_scenario(name)


def test_an_unreadable_station_file_name_is_a_scenario_error(tmp_path):
    sc = with_overrides(tiny(), **{"station.layout": "y" * 255})
    with pytest.raises(ScenarioError, match="station.layout"):
        sc.resolve(sc.station.layout, "layouts")


def test_a_wait_that_does_not_move_the_clock_raises_a_clear_error():
    good = tiny(**{"robots.reserve_frac": 0.99, "horizon.horizon_slots": 5})
    bad = good.model_copy(update={"tasks": good.tasks.model_copy(update={"wait_s": 1e-9})})
    sim = Simulation(bad, seed=1)
    sim.add_task(0, "gauge_reading")
    with pytest.raises(ScenarioError, match="tasks.wait_s"):
        while (d := sim.run_until_decision()) is not None:
            sim.answer(d, d.wait_action)


def test_waiting_at_the_shortest_wait_is_bounded_by_the_clock():
    sc = tiny(**{"robots.reserve_frac": 0.99, "tasks.wait_s": 1.0, "horizon.horizon_slots": 5})
    sim = Simulation(sc, seed=1)
    sim.run(make_policy("greedy", sc))
    n = sc.robots.count * sc.horizon.horizon_s / sc.tasks.wait_s
    assert sim.finished and sim.decisions <= n + sim.generated * sc.robots.count + 10


def _quiet_fold(slots_one_by_one: int) -> RunMetrics:
    fold = MetricsFold()
    fold._SLOTS_ONE_BY_ONE = slots_one_by_one
    fold.feed(RunStart(0.0, "quiet", 0, 1, 3, 2e5, 1.0, 100.0, 0.5, 0.5, 1.0, 0.25, True))
    fold.feed(IdleEnd(10.5, 0, 0.0, 400.0))
    fold.feed(IdleEnd(4000.2, 0, 10.5, 3.0))
    fold.feed(RunEnd(2e5))
    return fold.result()


def test_the_deficit_fold_jumps_over_quiet_slots_with_the_same_mean():
    reference = _quiet_fold(10**9)  # one slot at a time, as before
    jumped = _quiet_fold(64)
    assert jumped.mean_deficit_wh == pytest.approx(reference.mean_deficit_wh, rel=1e-12)
    assert jumped.mean_deficit_wh > 0


def test_finite_json_replaces_non_finite_numbers():
    out = finite_json({"a": math.inf, "b": [math.nan, 1.0], "c": {"d": -math.inf}, "e": 2})
    assert out == {"a": None, "b": [None, 1.0], "c": {"d": None}, "e": 2}


def test_json_output_is_strict(capsys, tmp_path):
    assert main(["--scenario", "tiny", "--seed", "2", "--json", "--twin"]) == 0
    text = capsys.readouterr().out
    assert "Infinity" not in text and "NaN" not in text
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))


def test_cli_refuses_a_bad_scenario_file_with_status_2(tmp_path, capsys):
    base = load_scenario("tiny")
    text = (
        f'name = "b"\n[station]\nlayout = "{base.resolve("tiny.txt", "layouts")}"\n'
        "[robots]\ncount = true\n"
        "[tasks.kinds.g]\nservice_s = 60.0\ninspect_wh = 1.0\n"
    )
    path = tmp_path / "b.toml"
    path.write_text(text)
    assert main(["--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "robots.count" in err and err.count("\n") == 1


def test_a_huge_station_file_is_refused_before_reading(tmp_path, monkeypatch):
    import desim.scenario as scenario_module

    monkeypatch.setattr(scenario_module, "MAX_STATION_FILE_BYTES", 100)
    (tmp_path / "big.txt").write_text("#" * 500)
    sc = with_overrides(tiny(), **{"station.layout": str(tmp_path / "big.txt")})
    with pytest.raises(ScenarioError, match="larger than 100 bytes"):
        sc.resolve(sc.station.layout, "layouts")


def test_the_twin_jumps_over_sync_periods_of_a_long_gap():
    from desim.twin import Twin

    sc = tiny(
        **{
            "twin.sync_s": 1.0,
            "tasks.routine_rate_per_min": 0.0,
            "tasks.emergent.rate_per_min": 0.0,
        }
    )
    physical = Simulation(sc, seed=1)
    policy = make_policy("greedy", sc)
    twin = Twin(physical, policy)
    physical.run_until_decision(until=1000.25)  # nothing happens: one gap of 1000 periods
    twin.tick()
    assert physical.now < twin.next_sync_t <= physical.now + 1.0
    assert twin.next_sync_t == pytest.approx(1001.0)
