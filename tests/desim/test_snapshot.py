"""Snapshots: round trip, JSON, identical continuation at many instants, refusal of bad data."""

from __future__ import annotations

import copy
import dataclasses
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from desim.errors import SnapshotError
from desim.policy import make_policy
from desim.records import Status
from desim.sim import Simulation
from desim.snapshot import from_dict, to_dict
from desim.trace import canonical_line
from tests.desim.helpers import tiny

HEADER = ("run_start", "task_carried")


def busy_tiny(**extra):
    """tiny with 4 robots on 2 docks, small batteries, faults and preemption: every status."""
    return tiny(
        **{
            "robots.count": 4,
            "robots.battery_wh": 12.0,
            "tasks.preempt": True,
            "tasks.routine_rate_per_min": 1.5,
            "faults.mtbf_s": 900.0,
            "faults.repair_s": 200.0,
            "horizon.horizon_slots": 90,
            **extra,
        }
    )


def _continuation(sim: Simulation, policy, until: float) -> list[str]:
    n0 = len(sim.recorder.events)
    sim.advance(until, policy)
    return [canonical_line(_body(e)) for e in sim.recorder.events[n0:] if e.kind not in HEADER]


def _body(e):
    """A record without what depends on the records before the continuation (run_end's digest
    of the whole trace)."""
    return dataclasses.replace(e, trace_digest="") if e.kind == "run_end" else e


def check_snapshot_at(sc, seed: int, t: float, policy_name: str = "greedy") -> Simulation:
    sim = Simulation(sc, seed=seed)
    pol = make_policy(policy_name, sc)
    pol.reset(seed)
    sim.advance(t, pol)
    snap = sim.snapshot()
    restored = Simulation.from_snapshot(snap, sc, station=sim.station)
    assert restored.snapshot() == snap
    assert from_dict(json.loads(json.dumps(to_dict(snap)))) == snap
    pol2 = copy.deepcopy(pol)
    end = sc.horizon.horizon_s
    a = _continuation(sim, pol, end)
    b = _continuation(restored, pol2, end)
    assert a == b
    return sim


def test_every_robot_status_round_trips_with_identical_continuation():
    sc = busy_tiny()
    seen: set[str] = set()
    for seed in range(4):
        for k in range(1, 30):
            t = k * 181.7
            sim = Simulation(sc, seed=seed)
            pol = make_policy("greedy", sc)
            sim.advance(t, pol)
            seen |= {r.status.value for r in sim.robots}
            if k % 3 == 0:
                check_snapshot_at(sc, seed, t)
    assert seen == {s.value for s in Status}, seen


@settings(
    max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    seed=st.integers(0, 5000),
    t=st.floats(1.0, 5300.0),
    policy=st.sampled_from(["greedy", "random"]),
    drop=st.booleans(),
)
def test_snapshot_at_random_instants(seed, t, policy, drop):
    sc = busy_tiny(**{"tasks.drop_late": drop, "tasks.routine_deadline_s": 500.0 if drop else None})
    check_snapshot_at(sc, seed, t, policy)


def test_snapshot_at_a_pending_decision_continues_identically():
    sc = busy_tiny()
    sim = Simulation(sc, seed=8)
    pol = make_policy("greedy", sc)
    for _ in range(25):
        d = sim.run_until_decision()
        sim.answer(d, pol.act(d))
    d = sim.run_until_decision()
    restored = Simulation.from_snapshot(sim.snapshot(), sc, station=sim.station)
    d2 = restored.run_until_decision()
    assert (d2.t, d2.robot, d2.mask.tolist()) == (d.t, d.robot, d.mask.tolist())
    assert d2.candidates == d.candidates
    sim.answer(d, pol.act(d))
    restored.answer(d2, pol.act(d2))
    end = sc.horizon.horizon_s
    assert _continuation(sim, pol, end) == _continuation(restored, pol, end)


def _snap_with(sim, robot=0, **changes):
    snap = sim.snapshot()
    rs = snap.robots[robot]
    record = dict(rs.record)
    fields = {k: v for k, v in changes.items() if k in ("cell", "status", "battery_now_wh")}
    record.update({k: v for k, v in changes.items() if k not in fields})
    robots = list(snap.robots)
    robots[robot] = dataclasses.replace(rs, record=tuple(record.items()), **fields)
    return dataclasses.replace(snap, robots=tuple(robots))


def test_inconsistent_snapshots_are_refused():
    sc = tiny()
    sim = Simulation(sc, seed=1)
    pol = make_policy("greedy", sc)
    sim.advance(400.0, pol)
    with pytest.raises(SnapshotError, match=r"robots\[0\].battery_wh: 999.0 outside"):
        Simulation.from_snapshot(_snap_with(sim, battery_wh=999.0), sc)
    with pytest.raises(SnapshotError, match=r"robots\[0\].cell: \(0, 0\) is blocked"):
        Simulation.from_snapshot(_snap_with(sim, cell=(0, 0)), sc)
    assert sim.robots[1].status is Status.IDLE
    waiting = sim.add_task(0, "gauge_reading").id
    snap = sim.snapshot()
    with pytest.raises(SnapshotError, match=f"task {waiting} is both waiting in Q and held"):
        Simulation.from_snapshot(_snap_with(sim, robot=1, task=waiting), sc)
    twice = dataclasses.replace(snap, waiting=(snap.waiting[0] * 2, *snap.waiting[1:]))
    with pytest.raises(SnapshotError, match="twice in the waiting queue"):
        Simulation.from_snapshot(twice, sc)
    with pytest.raises(SnapshotError, match="snapshot field .scenario.: missing"):
        from_dict({"t": 1.0})


def test_from_state_copies_every_field_of_the_records_a_new_task_field_too():
    """``Simulation.from_state`` copies records with ``dataclasses.replace``: every field, and
    a field a subclass of Task adds survives (a copy by position would drop it)."""
    from desim.records import Task, TaskState

    @dataclasses.dataclass(slots=True)
    class TaggedTask(Task):
        tag: str = "untagged"

    sc = tiny()
    plant = Simulation(sc, seed=1)
    robot = dataclasses.replace(plant.robots[0], status=Status.TRAVELLING, task=7, since_t=50.0)
    waiting = TaggedTask(3, 1, "visual", 2, 40.0, 30.0, 1.5, None, False, 30.0, tag="from the bus")
    busy = TaggedTask(
        7, 2, "visual", 1, 10.0, 20.0, 1.0, 300.0, True, 5.0, TaskState.IN_SERVICE, 0, 45.0
    )
    sim = Simulation.from_state(
        sc, t=60.0, robots=[robot], waiting=[waiting], known=[waiting, busy], next_task_id=8
    )
    assert sim.env.now == 60.0 and sim.next_task_id == 8 and not sim.rng
    assert [t.id for t in sim.queue.ordered()] == [3] and sorted(sim.tasks) == [3, 7]
    for original in (waiting, busy):
        copy = sim.tasks[original.id]
        assert copy is not original and type(copy) is TaggedTask
        assert dataclasses.astuple(copy) == dataclasses.astuple(original)
    assert sim.tasks[3].tag == "from the bus"
    assert sim.robots[0] is not robot and sim.robots[0] == robot
    decision = sim.build_decision(sim.robots[0])  # answers as a plant in that state would
    assert decision.t == 60.0
