"""Order updates (VDA 5050 2.0 section 6.6; desim/fleet/updates.py and the emulator's
order handling): the master appends an AGV's next task to its running order, the emulator
extends the order it runs, refuses a stale orderUpdateId or a base that does not start at the
last base node, and the store restores an updated order."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode, make_client
from desim.fleet.common import MAP_ID, SimClock, topic
from desim.fleet.emulator import EmulatedAgv, FleetEmulator
from desim.fleet.loopback import Loopback
from desim.fleet.master import MasterCore
from desim.fleet.messages import (
    Action,
    ActionParameter,
    Edge,
    Node,
    NodePosition,
    Order,
    dump,
    iso_timestamp,
)
from desim.fleet.store import MasterStore, identity_of, restore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env, _schema_invalid
from tests.desim.fleet.test_store import _check_store, _master_cmd, _stored_now

HEAVY = "gas_station_heavy"


def _header(i: int = 0) -> dict:
    return {
        "headerId": i,
        "timestamp": "2026-01-01T00:00:00.00Z",
        "version": "2.0.0",
        "manufacturer": "gastwin",
        "serialNumber": "agv0",
    }


def _inspect(aid: str, service: float = 10.0) -> Action:
    return Action(
        actionType="inspect",
        actionId=aid,
        blockingType="HARD",
        actionParameters=[
            ActionParameter(key="serviceTime", value=service),
            ActionParameter(key="kind", value="gauge_reading"),
        ],
    )


def _order(xs, first_seq=0, update=0, released=None, last_action=None, oid="o1") -> Order:
    """Nodes at (x, 0.5) for x in ``xs``, sequence ids from ``first_seq``."""
    released = released if released is not None else [True] * len(xs)
    nodes = [
        Node(
            nodeId=f"n{first_seq + 2 * i}",
            sequenceId=first_seq + 2 * i,
            released=released[i],
            actions=[last_action] if last_action is not None and i == len(xs) - 1 else [],
            nodePosition=NodePosition(x=x, y=0.5, mapId=MAP_ID, allowedDeviationXy=0.5),
        )
        for i, x in enumerate(xs)
    ]
    edges = [
        Edge(
            edgeId=f"e{first_seq + 2 * i + 1}",
            sequenceId=first_seq + 2 * i + 1,
            released=released[i + 1],
            startNodeId=nodes[i].nodeId,
            endNodeId=nodes[i + 1].nodeId,
            actions=[],
        )
        for i in range(len(xs) - 1)
    ]
    return Order(**_header(), orderId=oid, orderUpdateId=update, nodes=nodes, edges=edges)


def _agv() -> EmulatedAgv:
    sc = load_scenario("gas_station")
    return EmulatedAgv("agv0", 0, sc, 0.5, 0.5, sc.robots.battery_wh, 1)


def _errors(agv: EmulatedAgv) -> list[str]:
    return [e.errorType for e in agv.errors]


def test_the_emulator_extends_its_running_order_with_an_update():
    agv = _agv()
    assert agv.accept_order(_order([0.5, 2.5, 4.5], last_action=_inspect("a1")))
    agv.advance(3.0)  # under way
    assert agv.driving and agv.order.nodes[-1].nodeId == "n4"
    # the new base starts at the last base node (n4, sequenceId 4)
    assert agv.accept_order(
        _order([4.5, 6.5, 8.5], first_seq=4, update=1, last_action=_inspect("a2"))
    )
    assert agv.order_update == 1 and [n.nodeId for n in agv.order.nodes] == [
        "n0",
        "n2",
        "n4",
        "n6",
        "n8",
    ]
    assert [e.sequenceId for e in agv.order.edges] == [1, 3, 5, 7]
    agv.advance(200.0)
    assert agv.action_status == {"a1": "FINISHED", "a2": "FINISHED"}
    assert (agv.x, agv.last_node, agv.last_seq) == (8.5, "n8", 8)
    st = agv.state(_header())
    assert st.orderId == "o1" and st.orderUpdateId == 1 and st.nodeStates == []
    # once the order is over, an update starts where it stopped
    assert agv.accept_order(_order([8.5, 10.5], first_seq=8, update=2))
    agv.advance(210.0)
    assert agv.x == 10.5 and agv.errors == []


def test_the_emulator_refuses_a_stale_update_and_a_base_elsewhere():
    agv = _agv()
    assert agv.accept_order(_order([0.5, 2.5, 4.5], last_action=_inspect("a1", 60.0)))
    assert agv.accept_order(_order([4.5, 6.5], first_seq=4, update=2))
    assert agv.accept_order(_order([4.5, 6.5], first_seq=4, update=2))  # a resend: nothing
    assert agv.errors == []
    assert not agv.accept_order(_order([4.5, 6.5], first_seq=4, update=1))  # stale
    assert _errors(agv) == ["orderUpdateError"]
    refs = {r["referenceKey"]: r["referenceValue"] for r in agv.errors[0].errorReferences}
    assert refs["orderId"] == "o1" and "older" in agv.errors[0].errorDescription
    # a base that does not start at the last base node (n6, sequenceId 6)
    assert not agv.accept_order(_order([4.5, 8.5], first_seq=4, update=3))
    assert _errors(agv) == ["orderUpdateError"]
    assert "not at the last base node n6" in agv.errors[0].errorDescription
    assert agv.order_update == 2  # the order runs on
    agv.advance(200.0)
    assert agv.x == 6.5 and agv.action_status == {"a1": "FINISHED"}
    # a good update clears the refusal
    assert agv.accept_order(_order([6.5, 8.5], first_seq=6, update=3))
    assert agv.errors == []


def test_the_emulator_stops_at_the_end_of_the_base_until_the_horizon_is_released():
    agv = _agv()
    assert agv.accept_order(_order([0.5, 2.5, 4.5, 6.5], released=[True, True, False, False]))
    agv.advance(100.0)
    assert agv.x == 2.5 and not agv.driving and agv.last_node == "n2"
    st = agv.state(_header())
    assert [(n.nodeId, n.released) for n in st.nodeStates] == [("n4", False), ("n6", False)]
    # the update releases the horizon: the new base starts at n2
    assert agv.accept_order(_order([2.5, 4.5, 6.5], first_seq=2, update=1))
    agv.advance(200.0)
    assert agv.x == 6.5 and agv.state(_header()).nodeStates == []


def _taps():
    sent: list = []
    return sent, lambda o: sent.append((o.topic, o.kind, json.loads(o.payload)))


def test_the_master_appends_the_next_task_to_the_running_order():
    sc = with_run_options(load_scenario(HEAVY), horizon_slots=40)
    sent, tap = _taps()
    loop = Loopback(sc, "greedy", 1, tap=tap, master_kwargs={"order_updates": True})
    loop.run(sc.horizon.horizon_s)
    m, s = loop.master, loop.master.summary()
    assert s["accounted"], s
    assert m.counts["order_updates"] >= 10 and m.counts["updates_rejected"] == 0, m.counts
    assert loop.emulator.counts["orders_rejected"] == 0
    last: dict[str, dict] = {}
    for _t, kind, msg in sent:
        if kind != "order":
            continue
        prev = last.get(msg["serialNumber"])
        if msg["orderUpdateId"]:
            # the same order, the next update id, the new base at the last base node
            assert prev is not None and prev["orderId"] == msg["orderId"]
            assert msg["orderUpdateId"] == prev["orderUpdateId"] + 1
            end, first = prev["nodes"][-1], msg["nodes"][0]
            assert (first["nodeId"], first["sequenceId"]) == (end["nodeId"], end["sequenceId"])
        last[msg["serialNumber"]] = msg
    assert _schema_invalid([(t, msg) for t, _k, msg in sent]) == []
    assert all(len(v) == 1 for v in m.holders().values())
    # and every update's task was inspected by its AGV
    ids = {
        a["actionId"]
        for _t, kind, msg in sent
        if kind == "order" and msg["orderUpdateId"]
        for n in msg["nodes"]
        for a in n["actions"]
    }
    done = {a for e in loop.emulator.agvs for a, st in e.action_status.items() if st == "FINISHED"}
    assert len(ids) >= 10 and len(ids - done) <= len(loop.emulator.agvs) + 16


def test_a_refused_update_sends_its_task_back_to_the_queue():
    sc = with_run_options(load_scenario(HEAVY), horizon_slots=30)
    loop = Loopback(sc, "greedy", 2, master_kwargs={"order_updates": True})
    for agv in loop.emulator.agvs:  # AGVs that refuse every update (as one that has none)
        agv._update = lambda order, agv=agv: agv._reject(order, "no updates", "orderUpdateError")
    loop.run(sc.horizon.horizon_s)
    m, s = loop.master, loop.master.summary()
    assert m.counts["updates_rejected"] >= 3, m.counts
    assert m.counts["updates_rejected"] == m.counts["order_updates"] == m.counts["requeued"]
    assert s["accounted"] and s["completed"] >= 10, s  # the refused tasks went to new orders
    assert m.counts["orders_rejected"] == 0 and m.counts["handler_errors"] == 0


def test_the_store_restores_an_updated_order(tmp_path):
    sc = with_run_options(load_scenario(HEAVY), horizon_slots=60)
    loop = Loopback(sc, "greedy", 1, master_kwargs={"order_updates": True})
    store = MasterStore(
        tmp_path / "m.sqlite", identity_of(sc, 1, "greedy", [f"agv{i}" for i in range(4)])
    )
    loop.master.durable = True
    picked = None
    while loop.t < sc.horizon.horizon_s / 2 or picked is None:
        loop.step(1.0)
        store.commit(loop.master, full=True)
        picked = next((a for a in loop.master.agvs if a.next_kind == "task" and a.accepted), None)
        assert loop.t < sc.horizon.horizon_s, "no AGV was sent an update"
    fresh = MasterCore(
        sc,
        make_policy("greedy", sc),
        1,
        loop.clock,
        station=build_station(sc),
        order_updates=True,
    )
    fresh.policy.reset(1)
    restore(fresh, store.load())
    store.close()
    agv = fresh.agvs[picked.index]
    assert agv.order is not None and agv.order.orderId == picked.order.orderId
    assert agv.order.orderUpdateId == picked.order.orderUpdateId >= 1
    assert (agv.next_kind, agv.next_task, agv.task) == ("task", picked.next_task, picked.task)
    # the inspect actions of the order and of its update both name their tasks
    assert fresh._task_of_action == loop.master._task_of_action
    loop.master = fresh  # the restarted master goes on with the same AGVs
    loop.run(sc.horizon.horizon_s)
    s = fresh.summary()
    assert s["accounted"], s
    assert picked.task in fresh.completed and picked.next_task in fresh.completed
    assert all(len(v) == 1 for v in fresh.holders().values())


# ---------------------------------------------------------------------- over Mosquitto
def _publish(url: str, items: list[tuple[str, bytes]]) -> None:
    c = make_client(BrokerAddress.parse(url), "updates-test")
    c.connect("127.0.0.1", BrokerAddress.parse(url).port)
    c.loop_start()
    for t, p in items:
        c.publish(t, p, qos=0).wait_for_publish(5)
        time.sleep(0.3)
    c.disconnect()
    c.loop_stop()


def test_over_mosquitto_an_update_extends_the_running_order_and_a_stale_one_is_refused(
    mosquitto,
):
    sc = with_run_options(load_scenario("gas_station"), robots=1, horizon_slots=10)
    station = build_station(sc)
    emu = FleetEmulator(sc, 1, SimClock(1.0), station=station, alarms=False)
    node = EmulatorNode(emu, BrokerAddress.parse(mosquitto.url))
    rec = Recorder(mosquitto.url)
    th = threading.Thread(target=node.run, args=(60.0,), daemon=True)
    th.start()
    try:
        a = emu.agvs[0]
        end = time.monotonic() + 10
        while not any(t.endswith("/state") for t, _ in rec.decoded()):
            assert time.monotonic() < end, "no state from the emulator"
            time.sleep(0.1)
        x, y = a.x, a.y
        cell = station.grid.cell_m

        def at_y(o: Order) -> Order:
            return o.model_copy(
                update={
                    "nodes": [
                        n.model_copy(
                            update={"nodePosition": n.nodePosition.model_copy(update={"y": y})}
                        )
                        for n in o.nodes
                    ]
                }
            )

        order_t = topic("gastwin", "agv0", "order")
        first = at_y(_order([x, x + cell], last_action=_inspect("a1", 30.0)))
        upd = at_y(_order([x + cell, x + 2 * cell], first_seq=2, update=1))
        stale = at_y(_order([x + cell, x + 2 * cell], first_seq=2, update=0, oid="o1"))
        stale = stale.model_copy(update={"headerId": 7})
        _publish(
            mosquitto.url, [(order_t, dump(first)), (order_t, dump(upd)), (order_t, dump(stale))]
        )
        time.sleep(1.0)
    finally:
        node.stop()
        th.join(10)
        rec.close()
    states = [m for t, m in rec.decoded() if t.endswith("/state")]
    last = states[-1]
    assert last["orderId"] == "o1" and last["orderUpdateId"] == 1
    assert [n["nodeId"] for n in last["nodeStates"]][-1] == "n4"  # the update's node is its own
    errs = [e for e in last["errors"] if e["errorType"] == "orderUpdateError"]
    assert len(errs) == 1, last["errors"]
    refs = {r["referenceKey"]: r["referenceValue"] for r in errs[0]["errorReferences"]}
    assert refs["orderId"] == "o1" and refs["headerId"] == "7"
    assert _schema_invalid([(t, m) for t, m in rec.decoded()]) == []


@pytest.mark.slow
def test_over_mosquitto_the_master_with_updates_survives_kills(mosquitto, tmp_path):
    """``--order-updates on`` over Mosquitto with its store, killed with SIGKILL twice: every
    task is accounted for, no (orderId, orderUpdateId) carries two different messages, no
    task is inspected twice, and updates went out and were taken."""
    speed, seed, slots = 30.0, 2, 30
    sc = with_run_options(load_scenario(HEAVY), horizon_slots=slots)
    start = datetime.now(UTC) + timedelta(seconds=4)
    store = tmp_path / "master.sqlite"
    rec = Recorder(mosquitto.url)
    emu = EmulatorNode(
        FleetEmulator(sc, seed, SimClock(speed, start), station=build_station(sc)),
        BrokerAddress.parse(mosquitto.url),
    )
    t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 3 * speed,), daemon=True)
    t.start()
    cmd = _master_cmd(
        mosquitto.url,
        store,
        iso_timestamp(start),
        slots,
        speed,
        seed,
        "--scenario",
        HEAVY,
        "--order-updates",
        "on",
    )
    rng = np.random.default_rng(seed)
    try:
        for _ in range(2):
            before = _stored_now(store)
            proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            end = time.monotonic() + 90
            while _stored_now(store) <= before + 60 and time.monotonic() < end:
                assert proc.poll() is None, proc.stderr.read()[-2000:]
                time.sleep(0.05)
            time.sleep(float(rng.uniform(0.0, 2.0)))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        final = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    finally:
        emu.stop()
        t.join(15)
        rec.close()
    assert final.returncode == 0, final.stderr[-3000:]
    s = json.loads(final.stdout)
    assert s["accounted"], s
    assert s["counts"]["order_updates"] >= 3 and s["counts"]["restarts"] == 2, s["counts"]
    _check_store(store, s)
    shapes: dict = {}
    finished: dict = {}
    for tp, m in rec.decoded():
        if tp.endswith("/order"):
            shape = tuple(a["actionId"] for n in m["nodes"] for a in n["actions"])
            key = (m["orderId"], m["orderUpdateId"])
            assert shapes.setdefault(key, shape) == shape, key
        if tp.endswith("/state"):
            for a in m["actionStates"]:
                if "-inspect-t" in a["actionId"] and a["actionStatus"] == "FINISHED":
                    finished.setdefault(a["actionId"].rsplit("-t", 1)[1], set()).add(a["actionId"])
    assert {k: v for k, v in finished.items() if len(v) > 1} == {}
    assert any(k[1] > 0 for k in shapes)


@pytest.mark.parametrize(
    "args, word",
    [
        (["--order-updates", "maybe"], "--order-updates"),
        (["--order-updates", "on", "--order-update-lookahead-s", "-1"], "lookahead"),
    ],
)
def test_bad_order_update_options_are_one_error_line(args, word):
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "master",
            "--broker",
            "mqtt://127.0.0.1:1",
            "--scenario",
            "gas_station",
            *args,
        ],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and word in lines[-1] and "error" in lines[-1], done.stderr
