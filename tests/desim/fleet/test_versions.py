"""VDA 5050 2.1 and 3.0 beside 2.0 (issue 28 item 5): every message on the bus validates
against its own version's official schemas, the master speaks each AGV's version, and the
station's no-go zones reach 3.0 AGVs as a zoneSet and are never entered by a path."""

from __future__ import annotations

import json
import threading
from collections import Counter
from datetime import UTC, datetime

import numpy as np
import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import ALARM_TOPIC, SimClock
from desim.fleet.emulator import EmulatedAgv, FleetEmulator
from desim.fleet.loopback import Loopback
from desim.fleet.master import MasterCore
from desim.fleet.messages import (
    Action,
    ActionState,
    AgvPosition,
    BatteryState,
    Edge,
    Error,
    InstantActions,
    Node,
    NodePosition,
    Order,
    SafetyState,
    State,
    dump,
    iso_timestamp,
    parse,
)
from desim.fleet.schema import message_version, schema_errors, topics_of
from desim.fleet.versions import VERSIONS, from_wire, interface, normalize, to_wire
from desim.fleet.zones import (
    blocked_rectangles,
    order_zone_conflict,
    path_enters,
    segment_enters,
    take_zone_set,
    zone_set,
)
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder

MIXED = {"agv0": "2.0.0", "agv1": "2.1.0", "agv2": "3.0.0"}


def _scenario(slots=20):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=slots, robots=3)
    return with_overrides(
        sc,
        **{
            "tasks.preempt": True,
            "faults.mtbf_s": 900.0,
            "faults.repair_s": 120.0,
            "tasks.emergent.rate_per_min": 0.3,
            "robots.battery_wh": 120.0,
            "robots.initial_battery_frac": 0.3,
        },
    )


def _invalid(messages):
    """Each VDA 5050 message checked against the schemas of the version its topic prefix and
    header name: the (topic, version, first error) of those that fail, and the count per
    (version, topic) of those checked."""
    bad, seen = [], Counter()
    for t, data in messages:
        if not t.startswith("uagv/"):
            continue
        prefix, sub = "/".join(t.split("/")[:2]), t.rsplit("/", 1)[1]
        version = message_version(prefix, data)
        if version is None:
            bad.append((t, None, "no supported version"))
            continue
        seen[(version, sub)] += 1
        errors = schema_errors(sub, data, version)
        if errors:
            bad.append((t, version, errors[0]))
    return bad, seen


def _loopback(versions, slots=40):
    out = []
    sc = _scenario(slots)
    lb = Loopback(sc, "greedy", 5, tap=out.append, versions=versions)
    lb.run(sc.horizon.horizon_s, 1.0)
    msgs = [(o.topic, json.loads(o.payload)) for o in out if o.topic != ALARM_TOPIC]
    return lb, msgs


# ---------------------------------------------------------------------- schemas
def test_every_vendored_schema_is_a_valid_document_with_its_topics():
    for v in VERSIONS:
        for sub in topics_of(v):
            assert schema_errors(sub, [], v), (v, sub)  # not an object: refused
    assert set(topics_of("3.0.0")) - set(topics_of("2.1.0")) == {"zoneSet", "responses"}


def test_version_names_and_topics():
    assert normalize("2.1") == normalize("v2.1.0") == "2.1.0"
    with pytest.raises(ValueError, match="not supported"):
        normalize("1.1")
    assert [interface(v) for v in VERSIONS] == ["uagv/v2", "uagv/v2", "uagv/v3"]
    assert message_version("uagv/v2", {"version": "2.1.4"}) == "2.1.0"
    assert message_version("uagv/v2", {"version": "3.0.0"}) is None  # major disagrees
    assert message_version("uagv/v3", {}) is None
    assert message_version("uagv/v2", {}) == "2.0.0"


# ---------------------------------------------------------------------- master and emulator
@pytest.fixture(scope="module")
def runs():
    return {
        name: _loopback(versions)
        for name, versions in {
            "2.0": None,
            "2.1": dict.fromkeys(MIXED, "2.1.0"),
            "3.0": dict.fromkeys(MIXED, "3.0.0"),
            "mixed": MIXED,
        }.items()
    }


@pytest.mark.slow
def test_every_message_of_each_version_validates_against_its_own_schemas(runs):
    for name, (_lb, msgs) in runs.items():
        bad, seen = _invalid(msgs)
        assert bad == [], (name, bad[:3])
        kinds = {sub for _v, sub in seen}
        assert {"order", "instantActions", "state", "connection"} <= kinds, name
    _, seen = _invalid(runs["mixed"][1])
    assert {v for v, _ in seen} == set(VERSIONS)
    assert seen[("3.0.0", "zoneSet")] >= 1


def test_a_version_s_messages_fail_the_other_versions_schemas(runs):
    """The check has teeth: 3.0 states are not 2.x states, 2.0 states are not 3.0 ones."""
    states3 = [d for t, d in runs["3.0"][1] if t.endswith("/state")]
    states2 = [d for t, d in runs["2.0"][1] if t.endswith("/state")]
    assert states3 and states2
    assert schema_errors("state", states3[0], "2.0.0")
    assert schema_errors("state", states3[0], "2.1.0")
    assert schema_errors("state", states2[0], "3.0.0")
    cancels = [d for t, d in runs["2.0"][1] if t.endswith("/instantActions")]
    assert cancels and schema_errors("instantActions", cancels[0], "3.0.0")  # HARD


def test_the_fleet_runs_the_same_in_every_version(runs):
    """The translation loses nothing the master or the emulator uses: the same seed gives
    the same run, task for task, whatever versions the AGVs speak."""
    base = runs["2.0"][0].master.summary()
    assert base["completed"] > 0 and base["rejected"] == {}
    for name, (lb, _msgs) in runs.items():
        s = lb.master.summary()
        counts = {k: v for k, v in s["counts"].items() if not k.startswith("zone_")}
        assert counts == base["counts"], name
        rest = {k: v for k, v in s.items() if k != "counts"}
        assert rest == {k: v for k, v in base.items() if k != "counts"}, name


def test_topics_follow_each_agv_s_version(runs):
    prefixes = {t.split("/")[3]: "/".join(t.split("/")[:2]) for t, _ in runs["mixed"][1]}
    assert prefixes == {"agv0": "uagv/v2", "agv1": "uagv/v2", "agv2": "uagv/v3"}
    heads = {(t.split("/")[3], d["version"]) for t, d in runs["mixed"][1]}
    assert heads == set(MIXED.items())


def test_2_0_payloads_are_untouched():
    state = State(
        headerId=1,
        timestamp=iso_timestamp(),
        manufacturer="gastwin",
        serialNumber="agv0",
        orderId="",
        orderUpdateId=0,
        lastNodeId="",
        lastNodeSequenceId=0,
        nodeStates=[],
        edgeStates=[],
        driving=False,
        actionStates=[],
        batteryState=BatteryState(batteryCharge=50.0, charging=False),
        operatingMode="AUTOMATIC",
        errors=[],
        safetyState=SafetyState(),
    )
    assert dump(state) == dump(state, "2.0.0")
    assert b"instantActionStates" not in dump(state) and b"zoneSets" not in dump(state)


def _state3(**over):
    base = {
        "headerId": 1,
        "timestamp": iso_timestamp(),
        "manufacturer": "gastwin",
        "serialNumber": "agv0",
        "orderId": "o",
        "orderUpdateId": 0,
        "lastNodeId": "n",
        "lastNodeSequenceId": 0,
        "nodeStates": [],
        "edgeStates": [],
        "driving": False,
        "actionStates": [ActionState(actionId="a1", actionStatus="RUNNING")],
        "instantActionStates": [ActionState(actionId="c1", actionStatus="FINISHED")],
        "batteryState": BatteryState(batteryCharge=42.0, charging=True, reach=100.0),
        "operatingMode": "AUTOMATIC",
        "errors": [Error(errorType="orderError", errorLevel="WARNING")],
        "safetyState": SafetyState(),
        "agvPosition": AgvPosition(x=1, y=2, theta=0.5, mapId="station", positionInitialized=True),
    }
    return State(**{**base, **over})


def test_translation_to_3_0_and_back():
    wire = json.loads(dump(_state3(), "3.0.0"))
    assert schema_errors("state", wire, "3.0.0") == []
    assert wire["powerSupply"] == {"stateOfCharge": 42.0, "charging": True, "range": 100}
    assert wire["mobileRobotPosition"]["localized"] is True
    assert [a["actionId"] for a in wire["instantActionStates"]] == ["c1"]
    assert wire["errors"][0]["errorType"] == "VALIDATION_FAILURE"
    assert wire["safetyState"] == {"activeEmergencyStop": "NONE", "fieldViolation": False}
    back = parse(State, wire, "3.0.0")
    assert back.batteryState.batteryCharge == 42.0 and back.agvPosition.positionInitialized
    assert [a.actionId for a in back.actionStates] == ["a1", "c1"]  # one list for the twin
    order = Order(
        headerId=0,
        timestamp=iso_timestamp(),
        manufacturer="gastwin",
        serialNumber="agv0",
        orderId="o",
        orderUpdateId=0,
        nodes=[
            Node(
                nodeId="n0",
                sequenceId=0,
                released=True,
                actions=[
                    Action(actionType="x", actionId="a", blockingType="HARD", actionDescription="d")
                ],
                nodePosition=NodePosition(x=1, y=1, mapId="station", allowedDeviationXy=0.5),
            )
        ],
        edges=[
            Edge(
                edgeId="e",
                sequenceId=1,
                released=True,
                startNodeId="n0",
                endNodeId="n0",
                actions=[],
                maxSpeed=1.0,
            )
        ],
    )
    for v in ("2.1.0", "3.0.0"):
        w = json.loads(dump(order, v))
        assert schema_errors("order", w, v) == [] and w["version"] == v
        assert "allowedDeviationXy" not in w["nodes"][0]["nodePosition"]
        assert parse(Order, w, v) == order.model_copy(update={"version": v})
    w3 = json.loads(dump(order, "3.0.0"))
    assert w3["nodes"][0]["nodePosition"]["allowedDeviationXY"] == {"a": 0.5, "b": 0.5, "theta": 0}
    assert w3["nodes"][0]["actions"][0]["actionDescriptor"] == "d"
    assert w3["edges"][0]["maximumSpeed"] == 1.0
    cancel = Action(actionType="cancelOrder", actionId="c", blockingType="HARD")
    msg = InstantActions(**{k: getattr(order, k) for k in ("headerId", "timestamp", "manufacturer", "serialNumber")}, actions=[cancel], instantActions=[cancel])  # fmt: skip
    for v in ("2.1.0", "3.0.0"):
        w = json.loads(dump(msg, v))
        assert "instantActions" not in w and schema_errors("instantActions", w, v) == []
    assert json.loads(dump(msg, "3.0.0"))["actions"][0]["blockingType"] == "NONE"
    assert to_wire("state", {"a": 1}, "2.0.0") == {"a": 1}
    assert from_wire("state", [1], "3.0.0") == [1]


def _master(versions):
    sc = _scenario()
    pol = make_policy("greedy", sc)
    pol.reset(1)
    clock = SimClock(1.0, datetime(2026, 1, 1, tzinfo=UTC))
    return MasterCore(sc, pol, 1, clock, versions=versions, validate_incoming=True), clock


def test_a_message_of_another_version_than_the_agv_s_is_refused():
    master, clock = _master({"agv1": "2.1.0", "agv2": "3.0.0"})

    def state(serial, version):
        s = _state3(serialNumber=serial, timestamp=iso_timestamp(clock.wall(0.0)))
        return dump(s.model_copy(update={"instantActionStates": None}), version)

    master.receive("uagv/v2/gastwin/agv2/state", state("agv2", "2.0.0"))  # 3.0 AGV on v2
    master.receive("uagv/v2/gastwin/agv0/state", state("agv0", "2.1.0"))  # 2.0 AGV says 2.1
    master.receive("uagv/v2/gastwin/agv1/state", state("agv1", "2.0.0"))  # 2.1 AGV says 2.0
    master.receive("uagv/v3/gastwin/agv0/state", state("agv0", "3.0.0"))  # 2.0 AGV on v3
    assert master.rejected["version_mismatch"] == 4 and master.counts["states"] == 0
    master.receive("uagv/v3/gastwin/agv2/state", state("agv2", "3.0.0"))
    master.receive("uagv/v2/gastwin/agv1/state", state("agv1", "2.1.0"))
    assert master.counts["states"] == 2 and master.rejected["version_mismatch"] == 4
    with pytest.raises(ValueError, match="serial 'agv9'"):
        _master({"agv9": "2.1.0"})
    with pytest.raises(ValueError, match="not supported"):
        _master({"agv0": "1.1.0"})


def test_3_0_requests_are_answered_rejected_once():
    master, clock = _master({"agv0": "3.0.0"})
    req = {"requestId": "r1", "requestType": "ACCESS", "zoneId": "z", "zoneSetId": "s"}
    wire = json.loads(dump(_state3(timestamp=iso_timestamp(clock.wall(0.0))), "3.0.0"))
    wire["zoneRequests"] = [{**req, "requestStatus": "REQUESTED"}]
    assert schema_errors("state", wire, "3.0.0") == []
    out = master.receive("uagv/v3/gastwin/agv0/state", json.dumps(wire).encode())
    answers = [json.loads(o.payload) for o in out if o.kind == "responses"]
    assert len(answers) == 1 and answers[0]["responses"] == [
        {"requestId": "r1", "grantType": "REJECTED"}
    ]
    assert schema_errors("responses", answers[0], "3.0.0") == []
    sent = {o.kind for o in out}
    assert "zoneSet" in sent  # and the AGV lists no zone set: it is sent
    zs = next(json.loads(o.payload) for o in out if o.kind == "zoneSet")
    assert schema_errors("zoneSet", zs, "3.0.0") == []
    wire["headerId"] = 2
    out = master.receive("uagv/v3/gastwin/agv0/state", json.dumps(wire).encode())
    assert not [o for o in out if o.kind in ("responses", "zoneSet")]  # within resend_s


# ---------------------------------------------------------------------- zones
def test_zone_rectangles_cover_exactly_the_no_go_cells():
    station = build_station(_scenario())
    rects = blocked_rectangles(station)
    assert rects
    cm = station.grid.cell_m
    covered = np.zeros(station.grid.shape, dtype=int)
    for x0, y0, x1, y1 in rects:
        covered[round(y0 / cm) : round(y1 / cm), round(x0 / cm) : round(x1 / cm)] += 1
    nogo = np.array([[ch == "x" for ch in row.ljust(station.grid.width)] for row in station.legend])
    assert covered.max() == 1 and np.array_equal(covered == 1, nogo)
    zs = zone_set(station)
    assert {z["zoneType"] for z in zs["zones"]} == {"BLOCKED"}
    assert zs["zoneSetId"] == zone_set(station)["zoneSetId"]  # named by its content


def _corner_layout(tmp_path):
    """A dock and a point whose straight diagonal runs through the corner of an x cell."""
    text = "\n".join(
        [
            "#########",
            "#D......#",
            "#.......#",
            "#..x....#",
            "#.......#",
            "#...pT..#",
            "#.......#",
            "#########",
        ]
    )
    path = tmp_path / "corner.txt"
    path.write_text(text + "\n")
    sc = with_overrides(_scenario(), **{"station.layout": str(path)})
    return sc, build_station(sc)


def test_paths_never_enter_a_zone_not_even_at_a_corner(tmp_path):
    station = build_station(_scenario())
    rects = blocked_rectangles(station)
    cells = [p.cell for p in station.points] + list(station.docks)
    for a in cells[::3]:
        for b in cells:
            path = station.distances.path(a, b)
            if path is not None:
                assert path_enters(path.simplified().waypoints, rects) is None, (a, b)
    sc, small = _corner_layout(tmp_path)
    (rect,) = blocked_rectangles(small)
    cm = small.grid.cell_m
    # a diagonal that cuts the x cell's corner (row 3, col 3) is caught by the check ...
    assert segment_enters(
        small.grid.cell_center_xy((2, 2)), small.grid.cell_center_xy((4, 4)), rect
    )
    assert segment_enters(
        small.grid.cell_center_xy((2, 3)), small.grid.cell_center_xy((3, 4)), rect
    )
    assert not segment_enters((0.5 * cm, 0.5 * cm), (2.9 * cm, 0.5 * cm), rect)
    # ... and the planner's paths (no corner cutting) pass it by
    for a in [*small.docks, (1, 7), (2, 2), (2, 3)]:
        for b in [p.cell for p in small.points]:
            path = small.distances.path(a, b)
            assert path is not None and path_enters(path.simplified().waypoints, [rect]) is None


def test_the_master_never_sends_a_path_into_a_zone(tmp_path, monkeypatch):
    """A planner that cut the corner would have its order refused before it is sent."""
    import desim.fleet.orders as orders
    from planning import Path

    sc, station = _corner_layout(tmp_path)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    clock = SimClock(1.0, datetime(2026, 1, 1, tzinfo=UTC))
    master = MasterCore(sc, pol, 1, clock, station=station, versions={"agv0": "3.0.0"})
    agv = master.agvs[0]
    agv.x, agv.y = station.grid.cell_center_xy((2, 2))
    cutting = Path(np.array([station.grid.cell_center_xy(c) for c in ((2, 2), (4, 4))]))
    monkeypatch.setattr(orders, "path_to", lambda *_a: cutting)
    act = Action(actionType="startCharging", actionId="c", blockingType="HARD")
    with pytest.raises(ValueError, match="enters zone nogo-0"):
        master._order(agv, (4, 4), act)
    assert master.counts["zone_violations"] == 1


def test_an_emulated_3_0_agv_refuses_a_route_into_an_enabled_blocked_zone(tmp_path):
    sc, station = _corner_layout(tmp_path)
    agv = EmulatedAgv("agv0", 0, sc, *station.grid.cell_center_xy((2, 2)), 100.0, 1)
    agv.version = "3.0.0"
    zs = zone_set(station)
    take_zone_set(agv, {"zoneSet": zs})
    x, y = station.grid.cell_center_xy((4, 4))
    order = Order(
        headerId=0,
        timestamp=iso_timestamp(),
        manufacturer="gastwin",
        serialNumber="agv0",
        orderId="o1",
        orderUpdateId=0,
        nodes=[
            Node(
                nodeId="s",
                sequenceId=0,
                released=True,
                actions=[],
                nodePosition=NodePosition(x=agv.x, y=agv.y, mapId="station"),
            ),
            Node(
                nodeId="g",
                sequenceId=2,
                released=True,
                actions=[],
                nodePosition=NodePosition(x=x, y=y, mapId="station"),
            ),
        ],
        edges=[],
    )
    assert order_zone_conflict(agv, order) is None  # held, not enabled yet
    assert not take_zone_set(agv, {"zoneSet": zs})  # a duplicate is refused ...
    assert [e.errorType for e in agv.errors] == ["DUPLICATE_ZONE_SET"]  # ... with a warning
    agv.instant(
        InstantActions(
            headerId=0,
            timestamp=iso_timestamp(),
            manufacturer="gastwin",
            serialNumber="agv0",
            actions=[
                Action(
                    actionType="enableZoneSet",
                    actionId="z1",
                    blockingType="NONE",
                    actionParameters=[{"key": "zoneSetId", "value": zs["zoneSetId"]}],
                )
            ],
        )
    )
    assert agv.zone_status == {zs["zoneSetId"]: "ENABLED"}
    assert not agv.accept_order(order)
    wire = json.loads(dump(agv.state({"headerId": 1, "timestamp": iso_timestamp(),
                                      "manufacturer": "gastwin", "serialNumber": "agv0"}),
                           "3.0.0"))  # fmt: skip
    assert schema_errors("state", wire, "3.0.0") == []
    assert "NO_ROUTE_TO_TARGET" in {e["errorType"] for e in wire["errors"]}
    assert wire["zoneSets"] == [
        {"zoneSetId": zs["zoneSetId"], "mapId": "station", "zoneSetStatus": "ENABLED"}
    ]
    assert [a["actionId"] for a in wire["instantActionStates"]] == ["z1"]


# ---------------------------------------------------------------------- over Mosquitto
@pytest.mark.slow
def test_mixed_versions_over_mosquitto_every_message_valid(mosquitto):
    """agv0 speaks 3.0 (the first dispatched), agv1 2.1, agv2 2.0: a validating subscriber
    sees every message on the bus fit its own version's schemas, and the run is accounted
    with nothing refused."""
    versions = {"agv0": "3.0.0", "agv1": "2.1.0", "agv2": "2.0.0"}
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20, robots=3)
    rec = Recorder(mosquitto.url)
    station = build_station(sc)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    addr = BrokerAddress.parse(mosquitto.url)
    epoch = datetime.now(UTC)
    emu = EmulatorNode(
        FleetEmulator(sc, 1, SimClock(60, epoch), station=station, versions=versions), addr
    )
    master = MasterNode(
        MasterCore(sc, pol, 1, SimClock(60, epoch), station=station, versions=versions), addr
    )
    t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 3 * 60,), daemon=True)
    t.start()
    s = master.run(sc.horizon.horizon_s)
    emu.stop()
    t.join(15)
    rec.close()
    assert s["accounted"] and s["rejected"] == {}
    assert s["counts"]["zone_sets_sent"] >= 1
    bad, seen = _invalid(rec.decoded())
    assert bad == []
    for v in VERSIONS:
        assert seen[(v, "state")] > 10 and seen[(v, "connection")] >= 1, (v, seen)
    assert seen[("3.0.0", "zoneSet")] >= 1 and seen[("3.0.0", "order")] >= 1, (seen, s)
