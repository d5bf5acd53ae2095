"""The master's status (desim.fleet.status): its fields, its size bound for a big fleet, and the
publisher's timing; without a broker (the status over Mosquitto is in test_site.py)."""

from __future__ import annotations

import json

from desim.fleet.loopback import Loopback
from desim.fleet.status import HEARTBEAT_TOPIC, STATUS_TOPIC, StatusPublisher, status_payload
from desim.scenario import load_scenario, with_overrides, with_run_options

AGV_FIELDS = {"serial", "state", "task", "battery_pct", "report_age_s", "fault"}
TASK_FIELDS = {"id", "kind", "point", "priority", "state", "robot", "age_s", "deadline_in_s"}


def _loop(robots: int, rate: float, slots: int = 20) -> Loopback:
    sc = with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=slots),
        **{"robots.count": robots, "tasks.routine_rate_per_min": rate},
    )
    loop = Loopback(sc, "greedy", 1)
    loop.run(600.0, dt=5.0)
    return loop


def test_the_status_has_each_agv_and_each_open_task_with_their_fields():
    loop = _loop(4, 3.0)
    core = loop.master
    s = json.loads(status_payload(core, seq=7))
    assert s["seq"] == 7 and s["final"] is False and s["t_s"] == core.now
    assert [a["serial"] for a in s["agvs"]] == [a.serial for a in core.agvs]
    assert all(set(a) == AGV_FIELDS for a in s["agvs"])
    busy = {a.serial: a.task for a in core.agvs if a.task is not None}
    assert busy and {a["serial"]: a["task"] for a in s["agvs"] if a["task"] is not None} == busy
    assert all(a["state"] != "offline" and 0 < a["battery_pct"] <= 100 for a in s["agvs"])
    assert all(0 <= a["report_age_s"] <= 5.0 for a in s["agvs"])
    assert sorted(t["id"] for t in s["tasks"]) == sorted(core.tasks)
    assert all(set(t) == TASK_FIELDS for t in s["tasks"])
    assert s["summary"]["generated"] == core.counts["generated"]
    assert s["summary"]["open"] == len(core.tasks) and s["tasks_omitted"] == 0


def test_a_hundred_agvs_fit_and_the_bound_leaves_out_tasks_first_then_agvs():
    loop = _loop(100, 60.0, slots=40)
    core = loop.master
    full = status_payload(core, max_bytes=10**9)
    data = json.loads(full)
    print(f"status: {len(core.agvs)} AGVs, {len(core.tasks)} open tasks: {len(full)} bytes")
    assert len(data["agvs"]) == 100 and len(core.tasks) >= 100
    per_agv = len(json.dumps(data["agvs"], separators=(",", ":"))) / 100
    assert per_agv < 150  # about 100 bytes an AGV
    bounded = status_payload(core, max_bytes=16 * 1024)
    b = json.loads(bounded)
    assert len(bounded) <= 16 * 1024 and len(b["agvs"]) == 100 and b["agvs_omitted"] == 0
    assert b["tasks_omitted"] > 0 and len(b["tasks"]) + b["tasks_omitted"] == len(core.tasks)
    # alarms first, then by priority: what is left out is the least urgent
    kept = [(t["kind"] != "alarm", -t["priority"], t["id"]) for t in b["tasks"]]
    assert kept == sorted(kept)
    tiny = json.loads(status_payload(core, max_bytes=4096))
    assert tiny["tasks"] == [] and 0 < len(tiny["agvs"]) < 100
    assert len(tiny["agvs"]) + tiny["agvs_omitted"] == 100


def test_the_publisher_sends_status_and_heartbeat_on_their_periods_and_a_final_pair():
    loop = _loop(4, 1.0)
    pub = StatusPublisher(loop.master, every_s=2.0, heartbeat_s=0.5)
    first = pub.due(100.0)
    assert [t for t, _ in first] == [STATUS_TOPIC, HEARTBEAT_TOPIC]
    assert pub.due(100.4) == []
    assert [t for t, _ in pub.due(100.6)] == [HEARTBEAT_TOPIC]
    assert [t for t, _ in pub.due(102.1)] == [STATUS_TOPIC, HEARTBEAT_TOPIC]
    (st, stp), (hb, hbp) = pub.final()
    assert json.loads(stp)["final"] is True and json.loads(stp)["seq"] == 2
    assert json.loads(hbp)["alive"] is False and json.loads(hbp)["reason"] == "stopped"
    assert json.loads(pub.will()[1]) == {"v": 1, "alive": False, "reason": "connection lost"}
    off = StatusPublisher(loop.master, every_s=0.0, heartbeat_s=0.0)
    assert off.due(1.0) == [] and off.final() == [] and off.will() is None
