"""The digital twin: forecasts, sync under loss and latency, calibration, what-if forks."""

from __future__ import annotations

import dataclasses
import json

import pytest

from desim.cli import main
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import canonical_line
from desim.twin import Twin, run_with_twin
from tests.desim.helpers import tiny

NOT_COMPARED = ("run_start", "task_carried", "sync")


def _drive(physical: Simulation, twin: Twin, policy, until: float) -> None:
    while (d := physical.run_until_decision(until)) is not None:
        physical.answer(d, policy.act(d))
        twin.tick(on_decision=True)


def _lines(events, start=0):
    return [
        canonical_line(dataclasses.replace(e, trace_digest="") if e.kind == "run_end" else e)
        for e in events[start:]
        if e.kind not in NOT_COMPARED
    ]


@pytest.mark.parametrize("scenario", ["tiny", "gas_station"])
def test_noise_free_forecast_equals_what_the_plant_then_does(scenario):
    sc = with_overrides(
        load_scenario(scenario),
        **{
            "noise.speed_noise": 0.0,
            "noise.energy_noise": 0.0,
            "noise.service_noise": 0.0,
            "twin.calibrate": False,
            "horizon.horizon_slots": 60,
        },
    )
    physical = Simulation(sc, seed=4)
    policy = make_policy("greedy", sc)
    twin = Twin(physical, make_policy("greedy", sc))
    _drive(physical, twin, policy, 1500.0)
    twin.sync_now()
    ahead = twin.fork(arrivals="replay")
    start = len(physical.recorder.events)
    ahead.advance(3000.0, make_policy("greedy", sc))
    _drive(physical, twin, policy, 3000.0)
    forecast = [
        line.replace('"physical":false', '"physical":true')
        for line in _lines(ahead.recorder.events)
    ]
    actual = _lines(physical.recorder.events, start)
    assert len(actual) > 20
    assert forecast == actual


def test_lossy_late_sync_error_is_bounded_and_zero_after_a_sync():
    sc = tiny(
        **{
            "twin.sync_s": 60.0,
            "twin.sync_loss": 0.5,
            "horizon.horizon_slots": 120,
            "tasks.routine_rate_per_min": 1.0,
        }
    )
    physical, twin = run_with_twin(sc, make_policy("greedy", sc), make_policy("greedy", sc), seed=2)
    rep = twin.report
    assert rep.lost > 5 and rep.syncs > 5
    assert all(err < 1e-9 for _, err, _ in rep.after_sync)  # zero latency: exact after a sync
    last_ok = 0.0
    good = {t for t, _, _ in rep.after_sync}
    for t, err, _ in rep.errors:
        # the twin drifts at most as fast as the two robots can move apart since the last good sync
        assert err <= 2.5 * (t - last_ok) + 1e-9, (t, err, last_ok)
        if t in good:
            last_ok = t
    assert max(err for _, err, _ in rep.errors) > 0.0  # losing syncs does cost accuracy


def test_latency_keeps_after_sync_error_small():
    sc = tiny(**{"twin.sync_s": 60.0, "twin.sync_latency_s": 5.0, "horizon.horizon_slots": 60})
    physical, twin = run_with_twin(sc, make_policy("greedy", sc), make_policy("greedy", sc), seed=3)
    assert twin.report.syncs > 10
    assert max(err for _, err, _ in twin.report.after_sync) <= 2.5 * 5.0


def test_calibration_converges_to_a_slower_fleet():
    sc = with_overrides(load_scenario("gas_station"), **{"noise.speed_bias": -0.1})
    physical, twin = run_with_twin(sc, make_policy("greedy", sc), make_policy("greedy", sc), seed=1)
    hist = twin.calibrator.history
    errors = [abs(speed - 0.9) / 0.9 for _, speed, _ in hist]
    assert errors[0] > 0.05  # started from the nominal 1.0 m/s
    assert sum(errors[-10:]) / 10 < 0.02 < sum(errors[:10]) / 10
    assert physical.estimates.speed_mps < 0.92  # the allocators plan with the calibrated speed


def test_fork_runs_ahead_without_touching_twin_or_plant():
    sc = tiny()
    physical = Simulation(sc, seed=5)
    policy = make_policy("greedy", sc)
    twin = Twin(physical, make_policy("greedy", sc))
    _drive(physical, twin, policy, 500.0)
    before = (physical.snapshot(), twin.sim.snapshot(), len(physical.recorder.events))
    metrics, events = twin.lookahead(make_policy("greedy", sc), 600.0, arrivals="sample", seed=7)
    assert events and metrics.horizon_min == pytest.approx(10.0)
    assert (physical.snapshot(), twin.sim.snapshot(), len(physical.recorder.events)) == before
    with pytest.raises(ValueError, match="arrivals"):
        twin.fork(arrivals="sometimes")


def test_cli_twin_reports_tracking_errors(capsys):
    assert main(["--scenario", "tiny", "--twin", "--json"]) == 0
    twin = json.loads(capsys.readouterr().out)["twin"]
    for key in (
        "position_err_m_mean",
        "battery_err_wh_mean",
        "completion_forecast_err_min",
        "speed_estimate_err_pct",
        "syncs",
    ):
        assert key in twin
    assert twin["syncs"] > 0


def test_lookahead_metrics_count_work_already_under_way():
    sc = tiny(**{"tasks.routine_rate_per_min": 2.0})
    physical = Simulation(sc, seed=1)
    policy = make_policy("greedy", sc)
    twin = Twin(physical, make_policy("greedy", sc))
    _drive(physical, twin, policy, 400.0)
    twin.sync_now()
    busy = [r for r in twin.sim.robots if r.status.value in ("travelling", "inspecting")]
    assert busy, "the test needs robots mid-activity at the fork"
    metrics, _ = twin.lookahead(make_policy("greedy", sc), 600.0, arrivals="off")
    started_before = sum(1 for t in twin.sim.tasks.values() if t.start_t is not None)
    assert started_before > 0
    assert metrics.never_started <= metrics.generated - started_before
    assert metrics.mean_wait_min > 0.0
    assert metrics.utilization > 0.0 and metrics.makespan_min <= 10.0
    twin.close()
    assert twin.calibrator.feed not in physical.recorder._listeners
