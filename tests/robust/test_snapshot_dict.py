"""Defect 4 of issue 15: ``from_dict`` checks a snapshot's JSON completely and raises only
SnapshotError naming the field; a snapshot it accepts restores and runs to the horizon."""

from __future__ import annotations

import copy
import functools
import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from desim.errors import SnapshotError
from desim.policy import make_policy
from desim.sim import Simulation
from desim.snapshot import from_dict, to_dict
from tests.desim.test_snapshot import busy_tiny


@functools.cache
def _base() -> tuple[object, dict]:
    sc = busy_tiny(**{"horizon.horizon_slots": 30})
    sim = Simulation(sc, seed=3)
    pol = make_policy("greedy", sc)
    sim.advance(900.0, pol)
    data = json.loads(json.dumps(to_dict(sim.snapshot())))
    assert data["tasks"] and any(r["status"] != "idle" for r in data["robots"])
    return sc, data


def _counter(data: dict, name: str, value) -> None:
    for pair in data["counters"]:
        if pair[0] == name:
            pair[1] = value


def _record(data: dict, robot: int, name: str, value) -> None:
    for pair in data["robots"][robot]["record"]:
        if pair[0] == name:
            pair[1] = value


CASES = [
    ("counters.next_task_id", lambda d: _counter(d, "next_task_id", 0)),
    ("tasks[0].remaining_s", lambda d: d["tasks"][0].update(remaining_s=-5.0)),
    ("t", lambda d: d.update(t=-100.0)),
    ("counters.finished", lambda d: _counter(d, "finished", "yes")),
    ("robots[0].record.battery_wh", lambda d: _record(d, 0, "battery_wh", True)),
    ("robots[0].record.battery_wh", lambda d: _record(d, 0, "battery_wh", {"float": "nan"})),
    ("robots[1].status", lambda d: d["robots"][1].update(status="flying")),
    ("robots[0].record.task", lambda d: _record(d, 0, "task", 10**6)),
    ("tasks[0].priority", lambda d: d["tasks"][0].update(priority=10**30)),
    ("tasks[0].point", lambda d: d["tasks"][0].pop("point")),
    ("tasks[0].colour", lambda d: d["tasks"][0].update(colour="red")),
    ("dock_queues[0][0]", lambda d: d["dock_queues"][0].insert(0, 99)),
    ("rng.emergent", lambda d: d["rng"][0].__setitem__(1, {"bit_generator": "PCG64"})),
    ("fault_rng", lambda d: d.update(fault_rng=[])),
    ("waiting", lambda d: d.update(waiting="none")),
    ("robots", lambda d: d.update(robots=[])),
    ("seed", lambda d: d.update(seed=1.5)),
    ("physical", lambda d: d.update(physical=1)),
    ("deficit", lambda d: d.update(deficit=[0.0, 0])),
    ("preempt_requests[0][0]", lambda d: d.update(preempt_requests=[[7, 0]])),
]


@pytest.mark.parametrize(("field", "mutate"), CASES, ids=[c[0] for c in CASES])
def test_bad_snapshot_fields_are_one_snapshot_error_naming_the_field(field, mutate):
    _, data = _base()
    bad = copy.deepcopy(data)
    mutate(bad)
    with pytest.raises(SnapshotError) as err:
        from_dict(bad)
    assert f"'{field}'" in str(err.value), str(err.value)


def test_not_an_object_at_all():
    for junk in (None, 3, "x", [], [1, 2]):
        with pytest.raises(SnapshotError):
            from_dict(junk)  # type: ignore[arg-type]


def test_a_robot_off_the_scenarios_map_is_refused_at_restore():
    sc, data = _base()
    bad = copy.deepcopy(data)
    bad["robots"][0]["cell"] = [5000, 5000]
    with pytest.raises(SnapshotError, match="robots\\[0\\].cell"):
        Simulation.from_snapshot(from_dict(bad), sc)
    bad = copy.deepcopy(data)
    bad["tasks"][0]["point"] = 999
    with pytest.raises(SnapshotError, match="point"):
        Simulation.from_snapshot(from_dict(bad), sc)


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, (*path, i))
    yield path


JUNK = [
    None,
    True,
    False,
    0,
    -1,
    1,
    2**70,
    -1e300,
    1e300,
    0.5,
    "",
    "x",
    [],
    {},
    [0, 0],
    {"float": "inf"},
    {"float": "-inf"},
]


def mutate_snapshot(data: dict, choices: list[tuple[int, int]]) -> dict:
    """``data`` with some leaves changed: (index into the leaves, what to do): an index into
    JUNK replaces the leaf; -1 deletes it, -2 negates a number, -3 adds 1000 to it."""
    out = copy.deepcopy(data)
    paths = [p for p in _leaves(out) if p]
    for leaf, junk in choices:
        path = paths[leaf % len(paths)]
        node = out
        try:
            for key in path[:-1]:
                node = node[key]
            old = node[path[-1]]
            number = isinstance(old, int | float) and not isinstance(old, bool)
            if junk == -1 and isinstance(node, dict):
                node.pop(path[-1], None)
            elif junk == -2 and number:
                node[path[-1]] = -old - 1
            elif junk == -3 and number:
                node[path[-1]] = old + 1000
            else:
                node[path[-1]] = copy.deepcopy(JUNK[junk % len(JUNK)])
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed the parent
    return out


def check_snapshot_outcome(sc, data: dict) -> str:
    """'accepted' (restores and runs to the horizon) or 'refused' (SnapshotError)."""
    try:
        snap = from_dict(data)
        sim = Simulation.from_snapshot(snap, sc)
    except SnapshotError:
        return "refused"
    sim.run(make_policy("greedy", sc))
    assert sim.finished
    return "accepted"


@settings(
    max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(-3, 40)), min_size=1, max_size=3))
def test_mutated_snapshots_restore_or_raise_snapshot_error(choices):
    sc, data = _base()
    check_snapshot_outcome(sc, mutate_snapshot(data, choices))


@pytest.mark.slow
@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(-3, 40)), min_size=1, max_size=4))
def test_mutated_snapshots_long(choices):
    sc, data = _base()
    check_snapshot_outcome(sc, mutate_snapshot(data, choices))
