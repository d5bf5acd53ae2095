"""Interoperability: gastwin's master dispatches to two AGVs of Siemens' vda-5050-lib (npm,
MIT, VDA 5050 2.0; AgvController + VirtualAgvAdapter with an ``inspect`` action), which
validate every order and reject invalid ones. ``.ci/run`` installs the library with npm."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
from pathlib import Path

import pytest

from desim.fleet.bus import BrokerAddress, MasterNode
from desim.fleet.common import MAP_ID, SimClock
from desim.fleet.master import MasterCore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _schema_invalid

HERE = Path(__file__).parent / "interop"


def lib_node() -> str:
    """The ``node`` executable for the vda-5050-lib tests (skips where Node.js is missing;
    the library itself must be installed, as .ci/run does)."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not on the PATH: the vda-5050-lib interoperability test needs Node.js")
    assert (HERE / "node_modules" / "vda-5050-lib").is_dir(), (
        f"vda-5050-lib is not installed: run 'npm ci --prefix {HERE}' (as .ci/run does)"
    )
    return node


SPEED = 10.0


#: the library's AGVs by their own names (not gastwin's), on a map whose frame is offset from
#: the station's and turned by 30 degrees (issue 28)
LIB_FLEET = {
    "map_id": "hall-3",
    "frame": {"origin": [40.0, 7.5], "rotation_deg": 30.0},
    "agvs": [
        {"manufacturer": "vdalib", "serial_number": "V-001", "name": "lib-1"},
        {"manufacturer": "vdalib", "serial_number": "V-002", "name": "lib-2"},
    ],
}


@pytest.mark.slow
def test_master_drives_vda_5050_lib_agvs(mosquitto):
    """gastwin's master drives two vda-5050-lib AGVs named by their own manufacturer and
    serial numbers (``vdalib/V-001``, ``vdalib/V-002``: a fleet file), reporting on their own
    map (``hall-3``) in a frame offset and rotated from the station's: the library accepts
    every order (its first node where it stands, in its frame), drives it and reports
    FINISHED; every state it sends passes the master's checks."""
    from desim.fleet.fleetfile import fleet_scenario, parse_fleet

    node = lib_node()
    fleet = parse_fleet(LIB_FLEET, "lib-fleet.toml")
    sc = fleet_scenario(fleet, with_run_options(load_scenario("gas_station"), horizon_slots=20))
    station = build_station(sc)
    frame = fleet.frame
    agvs = []
    for i, entry in enumerate(fleet.agvs):
        dock = station.docks[i % len(station.docks)]
        x, y = frame.to_agv(*station.grid.cell_center_xy(dock))
        agvs.append(
            {
                "manufacturer": entry.manufacturer,
                "serial": entry.serial_number,
                "x": x,
                "y": y,
                "theta": frame.theta_to_agv(0.0),
                "node": f"c{dock[0]}-{dock[1]}",
            }
        )
    spec = {
        "manufacturer": "vdalib",
        "agvs": agvs,
        "mapId": fleet.map_id,
        "speed": sc.robots.speed_mps,
    }
    rec = Recorder(mosquitto.url)
    proc = subprocess.Popen(
        [node, str(HERE / "agvs.js"), mosquitto.url, str(SPEED), json.dumps(spec)],
        cwd=HERE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        pol = make_policy("greedy", sc)
        pol.reset(1)
        core = MasterCore(sc, pol, 1, SimClock(SPEED), station=station, stale_s=120.0, fleet=fleet)
        master = MasterNode(core, BrokerAddress.parse(mosquitto.url))
        feed = threading.Thread(target=_alarms, args=(mosquitto.url,), daemon=True)
        feed.start()
        s = master.run(sc.horizon.horizon_s)
    finally:
        proc.terminate()
        proc.wait(20)
        rec.close()
    assert s["accounted"], s
    assert s["counts"]["orders"] >= 2
    assert s["counts"].get("orders_rejected", 0) == 0, s  # the library accepted every order
    assert s["completed"] >= 2, s  # it drove them and reported FINISHED
    assert s["rejected"] == {}, s  # and every state it sent parsed and passed the checks
    assert sorted(s["agvs"]) == ["V-001", "V-002"]
    assert s["position_err_m_p95"] <= 1.0, s  # its positions mapped onto the station
    msgs = rec.decoded()
    sent = [(t, m) for t, m in msgs if t.endswith(("/order", "/instantActions"))]
    assert sent and _schema_invalid(sent) == []
    assert {t.split("/")[2] for t, _ in sent} == {"vdalib"}
    assert {
        n["nodePosition"]["mapId"] for t, m in sent if t.endswith("/order") for n in m["nodes"]
    } == {"hall-3"}
    finished = {
        a["actionId"]
        for t, m in msgs
        if t.endswith("/state")
        for a in m["actionStates"]
        if a["actionStatus"] == "FINISHED" and a.get("actionType") == "inspect"
    }
    assert len(finished) >= 2


def _alarms(url: str) -> None:
    """One alarm on gastwin's alarm topic, as a station's alarm system would raise it."""
    import time

    from desim.fleet.bus import make_client
    from desim.fleet.common import ALARM_TOPIC

    time.sleep(3)
    c = make_client(BrokerAddress.parse(url), "alarm-system")
    c.connect("127.0.0.1", BrokerAddress.parse(url).port)
    c.loop_start()
    c.publish(
        ALARM_TOPIC,
        json.dumps({"point": 3, "kind": "alarm", "priority": 3, "deadline_s": 600}),
        qos=1,
    ).wait_for_publish(5)
    c.disconnect()
    c.loop_stop()


def _lib_agv(node, url, serial, x, y, node_id, sc, refuse_kinds=()):
    spec = {
        "manufacturer": "gastwin",
        "agvs": [
            {"serial": serial, "x": x, "y": y, "node": node_id, "refuseKinds": list(refuse_kinds)}
        ],
        "mapId": MAP_ID,
        "speed": sc.robots.speed_mps,
    }
    proc = subprocess.Popen(
        [node, str(HERE / "agvs.js"), url, str(SPEED), json.dumps(spec)],
        cwd=HERE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    return proc


@pytest.mark.slow
def test_vda_5050_lib_preemption_and_restart(mosquitto):
    """One vda-5050-lib AGV through two of the issue 25 faults: an alarm preempts its routine
    task (cancelOrder, confirmed by the library, then the alarm's order); it is killed
    (SIGKILL) mid-order and started again where it stood (the master does not send it the
    stale order). No order is sent more than 1 + max_resends times, a task is never held by
    two AGVs, the run ends with its summary. (A rejected order: the test below.)"""
    import time

    node = lib_node()
    from desim.fleet.bus import make_client
    from desim.fleet.common import ALARM_TOPIC
    from desim.scenario import with_overrides
    from tests.desim.fleet.test_dependable import _double_held, _wait_until

    sc = with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=30, robots=1),
        **{"tasks.preempt": True, "tasks.emergent.rate_per_min": 0.0},
    )
    station = build_station(sc)
    dock = station.docks[0]
    x, y = station.grid.cell_center_xy(dock)
    rec = Recorder(mosquitto.url)
    procs = [_lib_agv(node, mosquitto.url, "agv0", x, y, f"c{dock[0]}-{dock[1]}", sc)]
    pol = make_policy("greedy", sc)
    pol.reset(1)
    core = MasterCore(sc, pol, 1, SimClock(SPEED), station=station, stale_s=120.0)
    master = MasterNode(core, BrokerAddress.parse(mosquitto.url))
    violations = []
    receive = core.receive

    def checked(t, p, wall=None):
        out = receive(t, p, wall)
        if _double_held(core):
            violations.append(t)
        return out

    core.receive = checked
    agv = core.agvs[0]
    marks: dict = {}
    addr = BrokerAddress.parse(mosquitto.url)

    def publish(t, payload):
        c = make_client(addr, f"tester-{time.monotonic_ns()}")
        c.connect("127.0.0.1", addr.port)
        c.loop_start()
        for tp, p in zip(t, payload, strict=True):
            c.publish(tp, p, qos=1).wait_for_publish(5)
        c.disconnect()
        c.loop_stop()

    def running_task():
        return agv.task is not None and agv.accepted and not agv.cancel_id

    def script():
        # 1. preemption
        assert _wait_until(running_task, 120)
        marks["preempted_task"] = agv.task
        point = next(p.id for p in station.points if p.id != core.tasks[agv.task].point)
        publish([ALARM_TOPIC], [json.dumps({"id": "x1", "point": point, "kind": "alarm"})])
        assert _wait_until(lambda: core.counts["preempted"] >= 1, 60)
        # 2. a restart where it stood, mid-order
        assert _wait_until(lambda: running_task() and agv.driving, 120)
        marks["old_order"] = agv.order.orderId
        marks["killed_task"] = agv.task
        procs[0].kill()
        procs[0].wait(10)
        assert _wait_until(lambda: agv.fault == "connectionbroken", 30)
        last = [m for t, m in rec.decoded() if t.endswith("agv0/state")][-1]
        p = last["agvPosition"]
        procs.append(_lib_agv(node, mosquitto.url, "agv0", p["x"], p["y"], last["lastNodeId"], sc))
        marks["restarted"] = len(rec.decoded())
        assert _wait_until(lambda: not agv.fault, 60)
        marks["done"] = True

    th = threading.Thread(target=lambda: marks.setdefault("error", _try(script)), daemon=True)
    th.start()
    try:
        s = master.run(sc.horizon.horizon_s)
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)
        rec.close()
    assert marks.get("error") is None and marks.get("done"), marks
    assert s["accounted"] and violations == [], (s, violations[:3])
    c = s["counts"]
    assert c["preemptions_asked"] >= 1 and c["cancels_confirmed"] >= 1 and c["preempted"] >= 1, c
    assert c.get("cancels_refused", 0) == 0, c  # the library took gastwin's cancelOrder
    msgs = rec.decoded()
    after = msgs[marks["restarted"] :]
    stale = [m for t, m in after if t.endswith("/order") and m["orderId"] == marks["old_order"]]
    assert stale == [], "the stale order went to the restarted AGV"
    sent: dict[str, int] = {}
    for t, m in msgs:
        if t.endswith("/order"):
            sent[m["orderId"]] = sent.get(m["orderId"], 0) + 1
    assert max(sent.values()) <= 1 + core.max_resends, sent
    # the alarm that preempted was done; the preempted task and the one the kill interrupted
    # were not lost (done later, once, or still open at the horizon); with the alarm and at
    # least one routine task done, the AGV worked before and after its restart
    alarm_tasks = {
        p["value"]
        for t, m in msgs
        if t.endswith("/order")
        for n in m["nodes"]
        for a in n["actions"]
        if {"key": "kind", "value": "alarm"} in a.get("actionParameters", [])
        for p in a["actionParameters"]
        if p["key"] == "taskId"
    }
    assert len(alarm_tasks) == 1 and alarm_tasks <= set(core.completed), (alarm_tasks, s)
    assert len(set(core.completed)) == len(core.completed), core.completed
    for task in (marks["preempted_task"], marks["killed_task"]):
        assert task in core.completed or task in core.tasks, (task, s)
    assert s["completed"] >= 2, s
    assert (
        _schema_invalid([(t, m) for t, m in msgs if t.endswith(("/order", "/instantActions"))])
        == []
    )


@pytest.mark.slow
def test_vda_5050_lib_rejected_order(mosquitto):
    """A rejected order, as the library really rejects one: agv0 cannot inspect an alarm (its
    ``inspect`` action refuses kind "alarm", so vda-5050-lib's isActionExecutable check answers
    the order with an ``orderError`` naming its orderId, every time, whatever the timing); it is
    alone when the alarm comes, so the alarm's order goes to it and is rejected. The master must
    recognise the error (not give the order up after its resends), never send the rejected
    order again, requeue the task, and go on: agv1, started once the rejection is seen, does
    the alarm. Every task accounted for once, never held by two AGVs.

    (Why a forged state does not do: the master plans the order from the twin's position, and
    the library checks the first node against its own position, so a forged far-away state
    would make a noRouteError, but the AGV's true state follows within 500 ms and wins on
    time, and while it runs routine work it is not free to be sent anything, so whether the
    order is planned from the forged position is a race.)"""

    node = lib_node()
    from desim.fleet.bus import make_client
    from desim.fleet.common import ALARM_TOPIC
    from desim.scenario import with_overrides
    from tests.desim.fleet.test_dependable import _double_held, _wait_until

    sc = with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=24, robots=2),
        **{"tasks.emergent.rate_per_min": 0.0},
    )
    station = build_station(sc)
    cells = [station.docks[i % len(station.docks)] for i in range(2)]
    xy = [station.grid.cell_center_xy(c) for c in cells]
    rec = Recorder(mosquitto.url)
    procs = [
        _lib_agv(
            node, mosquitto.url, "agv0", *xy[0], f"c{cells[0][0]}-{cells[0][1]}", sc, ["alarm"]
        )
    ]
    pol = make_policy("greedy", sc)
    pol.reset(1)
    core = MasterCore(sc, pol, 1, SimClock(SPEED), station=station, stale_s=120.0)
    master = MasterNode(core, BrokerAddress.parse(mosquitto.url))
    violations = []
    receive = core.receive

    def checked(t, p, wall=None):
        out = receive(t, p, wall)
        if _double_held(core):
            violations.append(t)
        return out

    core.receive = checked
    marks: dict = {}
    addr = BrokerAddress.parse(mosquitto.url)

    def script():
        assert _wait_until(lambda: core.agvs[0].seen, 30)
        c = make_client(addr, "alarm-system")
        c.connect("127.0.0.1", addr.port)
        c.loop_start()
        point = station.points[len(station.points) // 2].id
        c.publish(ALARM_TOPIC, json.dumps({"id": "a1", "point": point, "kind": "alarm"}), qos=1)
        c.loop_stop()
        c.disconnect()
        assert _wait_until(lambda: core.counts["orders_rejected"] >= 1, 90), "no rejection"
        procs.append(
            _lib_agv(node, mosquitto.url, "agv1", *xy[1], f"c{cells[1][0]}-{cells[1][1]}", sc)
        )
        marks["done"] = True

    th = threading.Thread(target=lambda: marks.setdefault("error", _try(script)), daemon=True)
    th.start()
    try:
        s = master.run(sc.horizon.horizon_s)
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)
        rec.close()
    assert marks.get("error") is None and marks.get("done"), marks
    assert s["accounted"] and violations == [], (s, violations[:3])
    c = s["counts"]
    assert c["orders_rejected"] >= 1 and c.get("orders_abandoned", 0) == 0, c
    msgs = rec.decoded()
    # the library's rejections: orderErrors naming the orderId, in agv0's states
    first_seen: dict[str, int] = {}
    for i, (t, m) in enumerate(msgs):
        if not t.endswith("agv0/state"):
            continue
        for e in m["errors"]:
            refs = {r["referenceKey"]: r["referenceValue"] for r in e.get("errorReferences", [])}
            if e["errorType"] == "orderError" and "orderId" in refs:
                assert e["errorDescription"].startswith("order action is not executable"), e
                first_seen.setdefault(refs["orderId"], i)
    assert first_seen, "the library rejected no order"
    orders = [(i, m) for i, (t, m) in enumerate(msgs) if t.endswith("/order")]
    again = [(m["orderId"], i) for i, m in orders if i > first_seen.get(m["orderId"], len(msgs))]
    assert again == [], f"a rejected order was sent again unchanged: {again[:3]}"
    # the rejected orders carried the alarm; agv1 did it, agv0 never ran it
    alarm_tasks = {
        p["value"]
        for i, m in orders
        if m["orderId"] in first_seen
        for n in m["nodes"]
        for a in n["actions"]
        for p in a.get("actionParameters", [])
        if p["key"] == "taskId"
    }
    assert len(alarm_tasks) == 1, alarm_tasks
    (task,) = alarm_tasks
    finished = {
        t.split("/")[-2]
        for t, m in msgs
        if t.endswith("/state")
        for a in m["actionStates"]
        if a["actionStatus"] == "FINISHED" and a["actionId"].endswith(f"-inspect-t{task}")
    }
    assert finished == {"agv1"}, finished
    assert sum(1 for t, m in orders if m["orderId"] in first_seen) >= 1
    assert s["completed"] >= 1, s


def _try(fn):
    try:
        fn()
    except BaseException as err:  # reported by the test, not lost in the thread
        return repr(err)
    return None
