"""The plant: analytic checks, invariants, faults, preemption, charging."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from desim.errors import PolicyError
from desim.records import Status
from desim.sim import Simulation
from desim.trace import ChargeStart, Fault, InspectStart, LegEnd, Preempted, Requeued, TaskArrived
from tests.desim.helpers import check_batteries, check_trace, corridor_scenario, run, tiny


def _drive(sim: Simulation, policy=None) -> None:
    from desim.policy import GreedyPolicy

    pol = policy or GreedyPolicy()
    while (d := sim.run_until_decision()) is not None:
        sim.answer(d, pol.act(d))


def test_corridor_takes_length_over_speed_and_wait_equals_travel(tmp_path):
    sc = corridor_scenario(tmp_path)
    sim = Simulation(sc, seed=0)
    task = sim.add_task(0, "gauge_reading")
    _drive(sim)
    events = sim.recorder.events
    leg = next(e for e in events if isinstance(e, LegEnd))
    start = next(e for e in events if isinstance(e, InspectStart))
    assert leg.distance_m == pytest.approx(7.0)
    assert leg.t == pytest.approx(7.0 / sc.robots.speed_mps, abs=1e-12)
    assert start.t == leg.t
    m = sim.metrics()
    assert m.completed == 1
    assert m.mean_wait_min == pytest.approx(7.0 / 60.0)
    assert m.completion_min == pytest.approx((7.0 + 30.0) / 60.0)
    assert task.id == 0


def test_corridor_energy_is_eta_times_distance_plus_inspection_plus_idle(tmp_path):
    sc = corridor_scenario(tmp_path)
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    _drive(sim)
    m = sim.metrics()
    idle_s = sc.horizon.horizon_s - 37.0
    expected = 0.05 * 7.0 + 1.0 + sc.robots.idle_w * idle_s / 3600.0
    assert m.energy_wh == pytest.approx(expected)
    r = sim.robots[0]
    assert r.battery_wh == pytest.approx(sc.robots.battery_wh - expected)


def test_slower_physical_robot_takes_longer(tmp_path):
    sc = corridor_scenario(tmp_path, **{"noise.speed_bias": -0.1})
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    _drive(sim)
    leg = next(e for e in sim.recorder.events if isinstance(e, LegEnd))
    assert leg.t == pytest.approx(7.0 / 0.9)


def test_masked_action_is_refused(tmp_path):
    sc = corridor_scenario(tmp_path)
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    d = sim.run_until_decision()
    assert d is not None and d.robot == 0
    assert not d.mask[d.charge_action]  # battery full
    with pytest.raises(PolicyError, match="masked"):
        sim.answer(d, d.charge_action)
    with pytest.raises(PolicyError, match="masked"):
        sim.answer(d, 3)  # empty candidate slot


def test_infeasible_task_is_masked_and_low_robot_charges(tmp_path):
    sc = corridor_scenario(
        tmp_path,
        **{
            "robots.initial_battery_frac": 0.152,
            "robots.battery_wh": 100.0,
            "horizon.horizon_slots": 40,
        },
    )
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    d = sim.run_until_decision()
    assert d is not None
    assert not d.mask[0], d.candidates[0]
    assert d.candidates[0].energy_margin_wh < 0
    assert d.mask[d.charge_action]
    sim.answer(d, d.charge_action)
    _drive(sim)
    kinds = [type(e).__name__ for e in sim.recorder.events]
    assert "ChargeStart" in kinds and "ChargeEnd" in kinds
    assert sim.metrics().completed == 1  # after charging it came back for the task


def test_wait_action_holds_until_next_arrival(tmp_path):
    sc = corridor_scenario(tmp_path)
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    d = sim.run_until_decision()
    sim.answer(d, d.wait_action)
    d2 = sim.run_until_decision()
    assert d2 is not None and d2.t == pytest.approx(sc.tasks.wait_s)


def test_preemption_keeps_arrival_and_remaining_service(tmp_path):
    sc = corridor_scenario(tmp_path, **{"tasks.preempt": True})
    sim = Simulation(sc, seed=0)
    routine = sim.add_task(0, "gauge_reading")
    d = sim.run_until_decision()
    sim.answer(d, 0)
    sim.env.run(until=20.0)  # 7 s travel, then 13 s into a 30 s inspection
    assert sim.robots[0].status is Status.INSPECTING
    alarm = sim.add_task(0, "alarm")
    d = sim.run_until_decision()
    assert d.preemptive and d.mask.tolist()[:2] == [True, False]  # only the alarm is valid
    sim.answer(d, 0)
    pre = [e for e in sim.recorder.events if isinstance(e, Preempted)]
    assert len(pre) == 1 and pre[0].task == routine.id and pre[0].by_task == alarm.id
    assert pre[0].remaining_s == pytest.approx(17.0)
    assert routine.arrival_t == 0.0 and routine.remaining_s == pytest.approx(17.0)
    _drive(sim)
    m = sim.metrics()
    assert m.completed == 2 and m.preempted == 1
    check_trace(sim.recorder.events, sim)


def test_fault_requeues_task_and_robot_recovers(tmp_path):
    sc = corridor_scenario(tmp_path, **{"faults.mtbf_s": 1e9, "faults.repair_s": 50.0})
    sim = Simulation(sc, seed=0)
    sim.robots[0].next_fault_t = math.inf  # replace the drawn fault by one at t = 3 s
    sim.add_task(0, "gauge_reading")
    d = sim.run_until_decision()
    sim.answer(d, 0)
    sim.env.run(until=3.0)
    sim._fail(sim.robots[0], "fault")
    r = sim.robots[0]
    assert r.status is Status.FAILED and r.x == pytest.approx(1.5 + 3.0)
    assert [type(e) for e in sim.recorder.events[-2:]] == [Fault, Requeued]
    _drive(sim)
    assert sim.metrics().completed == 1
    check_trace(sim.recorder.events, sim)


def test_decisions_in_robot_id_order_at_the_same_instant():
    sc = tiny(**{"tasks.routine_rate_per_min": 0.0, "tasks.emergent.rate_per_min": 0.0})
    sim = Simulation(sc, seed=0)
    sim.add_task(0, "gauge_reading")
    sim.add_task(1, "gauge_reading")
    d1 = sim.run_until_decision()
    sim.answer(d1, 0)
    d2 = sim.run_until_decision()
    assert (d1.robot, d2.robot) == (0, 1) and d1.t == d2.t == 0.0
    assert d2.candidates[0].task == 1  # the first task is gone from Q


SMALL = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 10_000),
        "preempt": st.booleans(),
        "faults": st.sampled_from([None, 900.0, 3000.0]),
        "battery": st.sampled_from([25.0, 60.0, 500.0]),
        "rate": st.sampled_from([0.3, 1.0, 2.0]),
        "drop": st.booleans(),
        "policy": st.sampled_from(["greedy", "random"]),
    }
)


@settings(
    max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(SMALL)
def test_invariants_over_seeds_and_small_scenarios(p):
    sc = tiny(
        **{
            "tasks.preempt": p["preempt"],
            "faults.mtbf_s": p["faults"],
            "faults.repair_s": 120.0,
            "robots.battery_wh": p["battery"],
            "tasks.routine_rate_per_min": p["rate"],
            "tasks.drop_late": p["drop"],
            "tasks.routine_deadline_s": 400.0 if p["drop"] else None,
            "horizon.horizon_slots": 40,
        }
    )
    sim = run(sc, p["seed"], policy=p["policy"], check=check_batteries)
    events = sim.recorder.events
    check_trace(events, sim)
    m = sim.metrics()
    # energy in the metrics is the sum over legs, inspections and idle stretches of the trace
    parts = sum(e.energy_wh for e in events if hasattr(e, "energy_wh"))
    assert m.energy_wh == pytest.approx(parts)
    assert m.energy_wh == pytest.approx(sim.energy_wh)
    assert m.completed + m.dropped + m.open_in_system == m.generated
    # a requeued task keeps its arrival time
    arrivals = {e.task: e.t for e in events if isinstance(e, TaskArrived)}
    for task in sim.tasks.values():
        assert task.arrival_t == arrivals[task.id]


def test_charging_happens_and_battery_never_below_zero():
    sc = tiny(**{"robots.battery_wh": 15.0, "horizon.horizon_slots": 120})
    sim = run(sc, 3, check=check_batteries)
    assert any(isinstance(e, ChargeStart) for e in sim.recorder.events)
    check_trace(sim.recorder.events, sim)


def test_the_queue_count_and_first_agree_with_the_candidate_order():
    from desim.queues import TaskQueue
    from desim.records import Task

    q = TaskQueue(3)
    tasks = [
        Task(i, 0, "k", 1 + i % 3, float(10 - i % 4), 1.0, 1.0, None, False, 1.0) for i in range(9)
    ]
    for t in tasks:
        q.push(t)
    q.remove(tasks[4])
    order = list(q.ordered())
    assert q.count == len(q) == 8 and bool(q) and len(order) == 8
    for n in range(0, 11):
        assert q.first(n) == order[:n]
    assert q.first(-1) == order
    for t in order:
        q.remove(t)
    assert q.count == 0 and not q and q.first(3) == []
