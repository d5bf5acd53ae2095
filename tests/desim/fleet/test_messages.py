"""Every message gastwin publishes validates against the official VDA 5050 2.0 schemas."""

from __future__ import annotations

import json

import pytest

from desim.fleet.common import ALARM_TOPIC, Outgoing
from desim.fleet.loopback import Loopback
from desim.fleet.messages import (
    Action,
    InstantActions,
    Node,
    NodePosition,
    Order,
    dump,
    iso_timestamp,
)
from desim.fleet.schema import schema_errors
from desim.scenario import load_scenario, with_overrides, with_run_options


def _header():
    return {
        "headerId": 3,
        "timestamp": iso_timestamp(),
        "manufacturer": "gastwin",
        "serialNumber": "agv0",
    }


def test_a_hand_made_order_validates_and_a_broken_one_does_not():
    order = Order(
        **_header(),
        orderId="o",
        orderUpdateId=0,
        edges=[],
        nodes=[
            Node(
                nodeId="n",
                sequenceId=0,
                released=True,
                actions=[Action(actionType="inspect", actionId="a", blockingType="HARD")],
                nodePosition=NodePosition(x=1.0, y=2.0, mapId="station"),
            )
        ],
    )
    data = json.loads(dump(order))
    assert schema_errors("order", data) == []
    del data["nodes"][0]["released"]
    data["orderUpdateId"] = "zero"
    errors = schema_errors("order", data)
    assert any("released" in e for e in errors) and any("orderUpdateId" in e for e in errors)


def test_instant_actions_validate():
    msg = InstantActions(
        **_header(), actions=[Action(actionType="cancelOrder", actionId="c", blockingType="HARD")]
    )
    assert schema_errors("instantActions", json.loads(dump(msg))) == []


@pytest.fixture(scope="module")
def published() -> list[Outgoing]:
    # faults, preemption and charging on, so that every kind of message gastwin sends appears
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=40, robots=3)
    sc = with_overrides(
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
    out: list[Outgoing] = []
    lb = Loopback(sc, "greedy", 5, tap=out.append)
    lb.run(sc.horizon.horizon_s, 1.0)
    return out


def test_every_published_message_is_schema_valid(published):
    kinds = {o.kind for o in published}
    assert {"order", "instantActions", "state", "connection", "alarm"} <= kinds
    for o in published:
        data = json.loads(o.payload)
        if o.topic == ALARM_TOPIC:
            assert isinstance(data["point"], int) and data["kind"] == "alarm"
            continue
        sub = o.topic.rsplit("/", 1)[1]
        assert schema_errors(sub, data) == [], (o.topic, data)


def test_orders_follow_the_standard(published):
    orders = [json.loads(o.payload) for o in published if o.kind == "order"]
    actions = {a["actionType"] for o in orders for n in o["nodes"] for a in n["actions"]}
    assert {"inspect", "startCharging"} <= actions
    for o in orders:
        nodes, edges = o["nodes"], o["edges"]
        assert [n["sequenceId"] for n in nodes] == list(range(0, 2 * len(nodes), 2))
        assert [e["sequenceId"] for e in edges] == list(range(1, 2 * len(nodes) - 1, 2))
        for e, a, b in zip(edges, nodes, nodes[1:], strict=False):
            assert (e["startNodeId"], e["endNodeId"]) == (a["nodeId"], b["nodeId"])
        final = nodes[-1]["actions"]
        assert len(final) == 1 and final[0]["blockingType"] == "HARD"
        if final[0]["actionType"] == "inspect":
            keys = {p["key"] for p in final[0]["actionParameters"]}
            assert {"taskId", "kind", "serviceTime"} <= keys
    cancels = [json.loads(o.payload) for o in published if o.kind == "instantActions"]
    assert cancels and all(a["actionType"] == "cancelOrder" for c in cancels for a in c["actions"])
