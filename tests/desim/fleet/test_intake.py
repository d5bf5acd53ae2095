"""The task intake (desim.fleet.intake): answers, refusals with their reasons, idempotent ids,
also across a store's restart; without a broker (the core) and over Mosquitto."""

from __future__ import annotations

import json

import pytest

from desim.fleet.common import SimClock, agv_serials
from desim.fleet.intake import INTAKE_MAX_BYTES, INTAKE_TOPIC, REPLY_PREFIX
from desim.fleet.master import MasterCore
from desim.fleet.store import MasterStore, identity_of, restore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station


@pytest.fixture(scope="module")
def sc():
    return with_run_options(load_scenario("gas_station"), horizon_slots=10)


def _core(sc):
    pol = make_policy("greedy", sc)
    pol.reset(1)
    return MasterCore(sc, pol, 1, SimClock(1.0), station=build_station(sc))


def _ask(core, req) -> tuple[str, dict]:
    payload = req if isinstance(req, bytes) else json.dumps(req).encode()
    (out,) = core.receive(INTAKE_TOPIC, payload)
    return out.topic, json.loads(out.payload)


def test_a_valid_request_is_a_task_and_its_answer_names_it(sc):
    core = _core(sc)
    topic, a = _ask(core, {"id": "r1", "client": "scada", "kind": "alarm", "point": 3})
    assert topic == f"{REPLY_PREFIX}/scada"
    assert a == {"id": "r1", "status": "accepted", "task": 0}
    t = core.tasks[0]
    spec = sc.tasks.emergent
    assert (t.point, t.kind, t.emergent, t.priority) == (3, "alarm", True, sc.tasks.levels)
    assert (t.service_s, t.deadline_t) == (spec.service_s, spec.deadline_s)
    req = {"id": "r2", "client": "scada", "kind": "valve_check", "point": 13}
    _, b = _ask(core, {**req, "priority": 3, "deadline_s": 900, "service_s": 60})
    t = core.tasks[b["task"]]
    assert (t.kind, t.emergent, t.priority, t.deadline_t, t.service_s) == (
        "valve_check",
        False,
        3,
        900.0,
        60.0,
    )
    assert core.counts["intake_accepted"] == 2 and core.counts["alarms"] == 1
    assert core.counts["generated"] == 2 and len(core.queue) == 2


@pytest.mark.parametrize(
    ("req", "code", "needle", "topic"),
    [
        (b"{not json", "not_json", "not a JSON document", REPLY_PREFIX),
        (b"[1, 2]", "not_json", "not a JSON object", REPLY_PREFIX),
        (b"x" * (INTAKE_MAX_BYTES + 1), "oversized", "at most 4096", REPLY_PREFIX),
        ({"id": "a", "kind": "alarm", "point": 1}, "bad_client", "client: required", REPLY_PREFIX),
        ({"id": "a", "client": "a/b", "kind": "alarm", "point": 1}, "bad_client", "client", REPLY_PREFIX),
        ({"client": "c", "kind": "alarm", "point": 1}, "bad_id", "id: required", "c"),
        ({"id": "a", "client": "c", "kind": "alarm", "point": 99}, "unknown_point", "point 99", "c"),
        ({"id": "a", "client": "c", "kind": "alarm", "point": True}, "bad_point", "point:", "c"),
        ({"id": "a", "client": "c", "kind": "boil", "point": 1}, "unknown_kind", "'boil'", "c"),
        ({"id": "a", "client": "c", "kind": "valve_check", "point": 0}, "unknown_kind", "point 0 needs none", "c"),
        ({"id": "a", "client": "c", "kind": "alarm", "point": 1, "x": 1}, "bad_field", "x: unknown field", "c"),
        ({"id": "a", "client": "c", "kind": "alarm", "point": 1, "deadline_s": -5}, "bad_field", "deadline_s", "c"),
        ({"id": "a", "client": "c", "kind": "alarm", "point": 1, "priority": 1}, "bad_field", "top priority 3", "c"),
        ({"id": "a", "client": "c", "kind": "gauge_reading", "point": 1, "priority": 4}, "bad_field", "not in 1..3", "c"),
    ],
)  # fmt: skip
def test_a_bad_request_is_refused_with_its_reason_counted_and_nothing_made(
    sc, req, code, needle, topic
):
    core = _core(sc)
    got_topic, a = _ask(core, req)
    assert got_topic == (topic if topic == REPLY_PREFIX else f"{REPLY_PREFIX}/{topic}")
    assert a["status"] == "refused" and a["code"] == code and needle in a["reason"], a
    assert core.rejected[f"intake_{code}"] == 1 and core.counts["handler_errors"] == 0
    assert core.counts["generated"] == 0 and not core.tasks


def test_a_repeated_id_is_the_same_task_and_the_same_answer(sc):
    core = _core(sc)
    req = {"id": "same", "client": "scada", "kind": "alarm", "point": 5}
    _, first = _ask(core, req)
    _, again = _ask(core, {**req, "point": 6})  # the id decides, not the content
    assert again == {**first, "duplicate": True}
    assert core.counts["generated"] == 1 and core.ignored["intake_duplicate"] == 1
    _, other = _ask(core, {**req, "client": "control-room"})  # ids are per client
    assert other["task"] == 1 and core.counts["generated"] == 2
    _, refused = _ask(core, {"id": "bad", "client": "scada", "kind": "alarm", "point": 99})
    _, fixed = _ask(core, {"id": "bad", "client": "scada", "kind": "alarm", "point": 9})
    assert refused["status"] == "refused" and fixed["status"] == "accepted"  # refusals: afresh


def test_the_id_map_survives_a_restart_from_the_store(sc, tmp_path):
    core = _core(sc)
    store = MasterStore(tmp_path / "m.sqlite", identity_of(sc, 1, "greedy", agv_serials(4)))
    req = {"id": "k-1", "client": "scada", "kind": "leak_sniffing", "point": 7}
    _, first = _ask(core, req)
    store.commit(core, full=False)  # what the bus node does before it publishes the answer
    fresh = _core(sc)
    restore(fresh, store.load())
    store.close()
    _, again = _ask(fresh, req)
    assert again == {**first, "duplicate": True}
    assert fresh.counts["generated"] == 1 and fresh.tasks[first["task"]].kind == "leak_sniffing"


def test_the_alarm_topic_still_works_beside_the_intake(sc):
    from desim.fleet.common import ALARM_TOPIC

    core = _core(sc)
    core.receive(ALARM_TOPIC, json.dumps({"id": "a1", "point": 2}).encode())
    _ask(core, {"id": "a1", "client": "scada", "kind": "alarm", "point": 2})
    assert core.counts["alarms"] == 2 and core.counts["generated"] == 2
