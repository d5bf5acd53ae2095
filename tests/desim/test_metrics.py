"""Metrics are pure functions of the trace; the online fold equals the offline one."""

from __future__ import annotations

import dataclasses
import json

import pytest

from desim.metrics import MetricsFold, RunMetrics, compute_metrics
from desim.policy import make_policy
from desim.sim import Simulation
from desim.trace import Recorder, read_trace
from tests.desim.helpers import tiny


def test_online_fold_equals_offline_and_file_replay(tmp_path):
    sc = tiny(**{"horizon.horizon_slots": 60, "tasks.preempt": True, "faults.mtbf_s": 1200.0})
    fold = MetricsFold()
    rec = Recorder(keep=True, path=tmp_path / "t.jsonl")
    rec.listen(fold.feed)
    sim = Simulation(sc, seed=9, recorder=rec)
    pol = make_policy("greedy", sc)
    pol.reset(9)
    sim.run(pol)
    rec.close()
    offline = compute_metrics(rec.events)
    assert fold.result() == offline
    replay = compute_metrics(read_trace(tmp_path / "t.jsonl"))
    for key in ("generated", "completed", "decisions", "faults", "preempted"):
        assert getattr(replay, key) == getattr(offline, key)
    for key in ("energy_wh", "cost", "distance_m", "mean_wait_min", "completion_min"):
        assert getattr(replay, key) == pytest.approx(getattr(offline, key), rel=1e-5, abs=1e-3)


#: the keys of the metrics dictionary before it became RunMetrics: --json, results.csv and the
#: result tables read them, so as_row keeps them (and their order)
ROW_KEYS = [
    "scenario",
    "seed",
    "robots",
    "horizon_min",
    "generated",
    "carried",
    "completed",
    "dropped",
    "completion_pct",
    "ceiling_pct",
    "completion_pct_by_priority",
    "emergent",
    "emergent_on_time_pct",
    "energy_wh",
    "charged_wh",
    "charges",
    "robots_charged",
    "mean_wait_min",
    "never_started",
    "completion_min",
    "time_in_system_min",
    "cost",
    "distance_m",
    "mean_queue",
    "mean_backlog",
    "mean_deficit_wh",
    "open_waiting",
    "open_in_system",
    "utilization",
    "makespan_min",
    "decisions",
    "faults",
    "preempted",
    "events",
]


def test_metrics_are_frozen_typed_and_their_row_keeps_the_keys():
    sc = tiny(**{"horizon.horizon_slots": 30})
    sim = Simulation(sc, seed=2)
    pol = make_policy("greedy", sc)
    pol.reset(2)
    m = sim.run(pol).metrics()
    assert isinstance(m, RunMetrics)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.completed = 0  # type: ignore[misc]
    row = m.as_row()
    assert list(row) == ROW_KEYS
    assert isinstance(row["mean_queue"], list) and isinstance(
        row["completion_pct_by_priority"], dict
    )
    assert json.loads(json.dumps(row)) == row  # plain JSON values
    assert RunMetrics.from_row(json.loads(json.dumps(row))) == m
    assert row["completed"] == m.completed and row["energy_wh"] == m.energy_wh


def test_cost_is_alpha_energy_plus_beta_phi_flow_time():
    sc = tiny()
    sim = Simulation(sc, seed=1)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    sim.run(pol)
    m = sim.metrics()
    lam = sc.lyapunov
    flow_min = m.completion_min * m.completed
    assert m.cost == pytest.approx(
        lam.w_energy * m.energy_wh + lam.w_time * lam.time_weight_wh_per_min * flow_min
    )


def test_queue_state_backlog_integral_matches_metric():
    sc = tiny()
    sim = Simulation(sc, seed=2)
    pol = make_policy("greedy", sc)
    pol.reset(2)
    sim.run(pol)
    qs = sim.queue_state()
    m = sim.metrics()
    assert qs.backlog_min == pytest.approx(m.mean_backlog * m.horizon_min)
    assert qs.energy_wh == pytest.approx(m.energy_wh)


def test_ceiling_counts_the_tasks_that_fit_before_the_end_and_bounds_completion():
    sc = tiny(**{"horizon.horizon_slots": 60})
    sim = Simulation(sc, seed=4)
    pol = make_policy("greedy", sc)
    pol.reset(4)
    sim.run(pol)
    m = sim.metrics()
    arrived = [e for e in sim.recorder.events if e.kind == "task_arrived"]
    fit = sum(1 for e in arrived if e.t + e.service_s <= m.horizon_min * 60.0)
    assert fit < len(arrived)  # this seed has a task too late to finish
    assert m.ceiling_pct == pytest.approx(100.0 * fit / len(arrived))
    assert m.completion_pct <= m.ceiling_pct


def test_time_in_system_counts_every_task_by_hand():
    """Three tasks: one completed (0 -> 60 s), one dropped (10 -> 50 s), one still waiting at
    the end (20 -> 120 s): (60 + 40 + 100) / 3 s; the wait counts the started one only."""
    from dataclasses import fields

    from desim.trace import Dropped, InspectEnd, InspectStart, RunEnd, RunStart, TaskArrived

    start_fields = {f.name for f in fields(RunStart)}
    values = {
        "t": 0.0,
        "scenario": "hand",
        "seed": 0,
        "robots": 1,
        "levels": 1,
        "horizon_s": 120.0,
        "slot_s": 60.0,
        "battery_wh": 100.0,
        "w_energy": 0.5,
        "w_time": 0.5,
        "time_weight_wh_per_min": 1.0,
        "budget_wh_per_slot": 1.0,
        "physical": True,
    }
    events = [
        RunStart(**{k: v for k, v in values.items() if k in start_fields}),
        TaskArrived(0.0, 0, 0, "gauge", 1, 30.0, None, False),
        TaskArrived(10.0, 1, 0, "gauge", 1, 30.0, 50.0, False),
        TaskArrived(20.0, 2, 0, "gauge", 1, 30.0, None, False),
        InspectStart(30.0, 0, 0, 30.0, 30.0),
        Dropped(50.0, 1),
        InspectEnd(60.0, 0, 0, 1.0, True),
        RunEnd(120.0),
    ]
    m = compute_metrics(events)
    assert m.time_in_system_min == pytest.approx((60.0 + 40.0 + 100.0) / 3 / 60.0)
    assert m.mean_wait_min == pytest.approx(30.0 / 60.0)
    assert m.never_started == 2
