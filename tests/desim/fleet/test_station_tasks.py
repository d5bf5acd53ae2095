"""Tasks from the station and the status for its systems (issue 28, item 2-3), over a real
Mosquitto: the plan's rounds served with no Poisson arrivals; the intake topic's answers,
refusals and idempotent ids, also across a master restart; the retained status and heartbeat
read by a late subscriber with ``mosquitto_sub``, the final status and the last will."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import threading
import time
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode, make_client
from desim.fleet.common import SimClock, agv_serials
from desim.fleet.emulator import FleetEmulator
from desim.fleet.fleetfile import PlanEntry
from desim.fleet.intake import INTAKE_TOPIC, REPLY_PREFIX
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp
from desim.fleet.plan import PlanSchedule, day_start_s, load_plan, plan_digest, use_plan
from desim.fleet.status import HEARTBEAT_TOPIC, STATUS_TOPIC
from desim.fleet.store import MasterStore, identity_of, restore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env
from tests.desim.fleet.test_dependable import Rig, _wait_until
from tests.desim.fleet.test_store import _check_store, _master_cmd, _stored_now


def _no_alarms(slots: int):
    return with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=slots),
        **{"tasks.emergent.rate_per_min": 0.0},
    )


class Client:
    """A station system on the bus: publishes requests, keeps the answers on its reply topic."""

    def __init__(self, url: str, name: str = "scada"):
        self.name = name
        self.answers: list[tuple[str, dict]] = []
        self._lock = threading.Lock()
        ready = threading.Event()
        addr = BrokerAddress.parse(url)
        self.c = make_client(addr, f"{name}-{time.monotonic_ns()}")
        self.c.on_message = self._on_message
        self.c.on_connect = lambda c, *_: (
            c.subscribe([(f"{REPLY_PREFIX}/{name}", 1), (REPLY_PREFIX, 1)]),
            ready.set(),
        )
        self.c.connect_async(addr.host, addr.port)
        self.c.loop_start()
        assert ready.wait(10)
        time.sleep(0.2)

    def _on_message(self, _c, _u, msg) -> None:
        with self._lock:
            self.answers.append((msg.topic, json.loads(msg.payload)))

    def ask(self, req) -> None:
        payload = req if isinstance(req, bytes) else json.dumps(req)
        self.c.publish(INTAKE_TOPIC, payload, qos=1).wait_for_publish(5)

    def wait(self, n: int, timeout_s: float = 30.0) -> list[tuple[str, dict]]:
        assert _wait_until(lambda: len(self.answers) >= n, timeout_s), self.answers
        with self._lock:
            return list(self.answers)

    def close(self) -> None:
        self.c.disconnect()
        self.c.loop_stop()


def _sub_one(url: str, topic: str) -> dict:
    """What a dashboard reads: ``mosquitto_sub -t TOPIC -C 1`` (the retained message)."""
    port = BrokerAddress.parse(url).port
    out = subprocess.run(
        ["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-t", topic, "-C", "1", "-W", "10"],
        capture_output=True,
        text=True,
        timeout=20,
        check=True,
    )
    return json.loads(out.stdout)


@pytest.mark.slow
def test_plan_rounds_are_served_and_no_poisson_task_arrives(mosquitto):
    sc = _no_alarms(20)  # 1200 s at 60x: 20 s
    entries = [PlanEntry(point=p, interval_h=0.1, kind="gauge_reading", service_s=60.0) for p in (1, 2, 13)]  # fmt: skip
    rig = Rig(sc, 1, mosquitto.url, speed=60)
    use_plan(rig.core, entries)
    s = rig.run()
    rounds = PlanSchedule(entries, sc, rig.core.station).advance(rig.core.now)
    assert len(rounds) == 3 * 4  # at 0, 360, 720 and 1080 s
    assert s["generated"] == len(rounds) and s["accounted"], s
    assert s["completed"] >= 9 and s["counts"].get("dispatch_errors", 0) == 0, s
    assert {t.point for t in rig.core.tasks.values()} <= {1, 2, 13}
    assert rig.violations == []


@pytest.mark.slow
def test_intake_answers_accepts_refuses_and_is_idempotent_while_the_fleet_serves(mosquitto):
    sc = _no_alarms(12)
    rig = Rig(sc, 1, mosquitto.url, speed=60)
    use_plan(rig.core, [PlanEntry(point=40, interval_h=10.0, kind="thermal_scan")])
    client = Client(mosquitto.url)

    def ask():
        time.sleep(1.5)
        client.ask({"id": "a-1", "client": "scada", "kind": "alarm", "point": 17})
        client.ask({"id": "r-1", "client": "scada", "kind": "valve_check", "point": 14})
        client.ask({"id": "b-1", "client": "scada", "kind": "alarm", "point": 999})
        client.ask(b"{oops")
        client.ask({"id": "a-1", "client": "scada", "kind": "alarm", "point": 17})

    try:
        s = rig.run(during=ask)
        answers = client.wait(5)
    finally:
        client.close()
    by = {(t, a.get("id"), a.get("duplicate", False)): a for t, a in answers}
    mine = f"{REPLY_PREFIX}/scada"
    a1 = by[(mine, "a-1", False)]
    assert a1["status"] == "accepted" and by[(mine, "a-1", True)]["task"] == a1["task"]
    assert by[(mine, "r-1", False)]["status"] == "accepted"
    assert by[(mine, "b-1", False)]["code"] == "unknown_point"
    assert by[(REPLY_PREFIX, None, False)]["code"] == "not_json"
    # the plan's one round and the two accepted requests; both served
    assert s["generated"] == 3 and s["accounted"], s
    assert {a1["task"], by[(mine, "r-1", False)]["task"]} <= set(rig.core.completed), s
    assert s["rejected"]["intake_unknown_point"] == 1 and s["rejected"]["intake_not_json"] == 1
    assert s["counts"]["alarms"] == 1 and s["ignored"]["intake_duplicate"] == 1


def test_a_repeated_id_after_a_master_restart_is_the_same_task(mosquitto, tmp_path):
    sc = _no_alarms(60)
    plan = [PlanEntry(point=40, interval_h=10.0, kind="thermal_scan")]  # one task at t = 0
    path = tmp_path / "master.sqlite"
    ident = identity_of(sc, 1, "greedy", agv_serials(sc.robots.count), plan=plan_digest(plan))
    clock = SimClock(30.0)
    client = Client(mosquitto.url)
    req = {"id": "ticket-7", "client": "scada", "kind": "leak_sniffing", "point": 21}
    cores = []
    try:
        for run in range(2):
            store = MasterStore(path, ident)
            core = MasterCore(sc, make_policy("greedy", sc), 1, clock, station=build_station(sc))
            use_plan(core, plan)
            if not store.fresh():
                restore(core, store.load())
            node = MasterNode(core, BrokerAddress.parse(mosquitto.url), store=store)
            t = threading.Thread(target=node.run, args=(1e9,), daemon=True)
            t.start()
            assert node.link.up.wait(10)
            time.sleep(0.3)
            client.ask(req)
            client.wait(run + 1)
            node.stop()
            t.join(15)
            store.close()
            cores.append(core)
        first, again = (a for _, a in client.answers)
    finally:
        client.close()
    assert first == {"id": "ticket-7", "status": "accepted", "task": first["task"]}
    assert again == {**first, "duplicate": True}
    core = cores[1]
    assert core.counts["restarts"] == 1 and core.ignored["intake_duplicate"] == 1
    assert core.counts["generated"] == 2 == cores[0].counts["generated"]  # the round, the ticket
    assert core.tasks[first["task"]].point == 21


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("mosquitto_sub") is None, reason="mosquitto_sub missing")
def test_the_status_is_retained_for_a_late_reader_and_final_at_the_stop(mosquitto):
    sc = _no_alarms(30)
    rig = Rig(sc, 1, mosquitto.url, speed=30)
    rig.master.status.every_s = 0.25
    seen: dict = {}

    def read_late():
        time.sleep(4.0)  # well after the first status: only a retained one is read at once
        seen["status"] = _sub_one(mosquitto.url, STATUS_TOPIC)
        seen["heartbeat"] = _sub_one(mosquitto.url, HEARTBEAT_TOPIC)
        rec = Recorder(mosquitto.url, topics=(HEARTBEAT_TOPIC,))
        sock = rig.master.client.socket()  # the master's link breaks without DISCONNECT
        if sock is not None:
            sock.close()
        _wait_until(lambda: any(not m["alive"] for _, m in rec.decoded()), 10)
        seen["will"] = [m for _, m in rec.decoded() if not m["alive"]]
        rec.close()

    s = rig.run(during=read_late, horizon_s=12 * 30.0)
    st = seen["status"]
    assert st["final"] is False and st["seq"] >= 3 and len(st["agvs"]) == 4
    assert {a["serial"] for a in st["agvs"]} == {"agv0", "agv1", "agv2", "agv3"}
    assert all(
        set(a) == {"serial", "state", "task", "battery_pct", "report_age_s", "fault"}
        for a in st["agvs"]
    )
    assert all(a["state"] != "offline" and a["battery_pct"] > 0 for a in st["agvs"])
    assert {"generated", "completed", "dropped", "open", "queue"} <= set(st["summary"])
    assert all({"id", "kind", "point", "state", "robot"} <= set(t) for t in st["tasks"])
    assert len(st["tasks"]) == st["summary"]["open"]
    assert seen["heartbeat"]["alive"] is True and seen["heartbeat"]["uptime_s"] > 3.0
    assert seen["will"] and seen["will"][0]["reason"] == "connection lost"
    final = _sub_one(mosquitto.url, STATUS_TOPIC)
    assert final["final"] is True and final["summary"]["generated"] == s["generated"]
    assert final["summary"]["completed"] == s["completed"]
    beat = _sub_one(mosquitto.url, HEARTBEAT_TOPIC)
    assert beat["alive"] is False and beat["reason"] == "stopped"


@pytest.mark.slow
def test_plan_rounds_through_kill_minus_nine_of_the_master_none_lost_none_twice(
    mosquitto, tmp_path
):
    """``master --plan FILE --store PATH`` killed with SIGKILL at random instants and started
    again: the tasks generated are exactly the plan's rounds up to where the last run ended
    (a round taken twice would be one more, a lost one one less), and the store holds each."""
    plan_file = tmp_path / "plan.toml"
    plan_file.write_text(
        '[[plan]]\nequipment = "meter"\ninterval_h = 0.05\nkind = "valve_check"\n'
        "service_s = 60.0\n\n[[plan]]\npoint = 22\ninterval_h = 0.08\n"
    )
    slots, speed, seed = 14, 30.0, 2
    sc = _no_alarms(slots)  # the emulator raises no alarms: every task is the plan's
    start = datetime.now(UTC) + timedelta(seconds=4)
    epoch = iso_timestamp(start)
    store = tmp_path / "master.sqlite"
    emu = EmulatorNode(
        FleetEmulator(sc, seed, SimClock(speed, start), station=build_station(sc)),
        BrokerAddress.parse(mosquitto.url),
    )
    t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 3 * speed,), daemon=True)
    t.start()
    cmd = _master_cmd(mosquitto.url, store, epoch, slots, speed, seed, "--plan", str(plan_file))
    rng = np.random.default_rng(seed)
    try:
        for _ in range(3):
            before = _stored_now(store)
            proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
            end = time.monotonic() + 90
            while _stored_now(store) <= before and time.monotonic() < end:
                assert proc.poll() is None, proc.stderr.read()[-2000:]
                time.sleep(0.05)
            time.sleep(float(rng.uniform(0.0, 2.0)))
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        final = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    finally:
        emu.stop()
        t.join(15)
    assert final.returncode == 0, final.stderr[-3000:]
    s = json.loads(final.stdout)
    plan = PlanSchedule(load_plan(plan_file), sc, build_station(sc), day_start_s(start))
    rounds = plan.advance(s["t_s"])
    assert s["generated"] == len(rounds) and s["accounted"], (s, len(rounds))
    assert s["counts"]["restarts"] == 3, json.dumps(s)
    _check_store(store, s)
    # the same store with another plan, or none, is refused with one error line
    bad = subprocess.run(
        cmd[: cmd.index("--plan")], env=_env(), capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "a store of another run (plan" in bad.stderr, bad.stderr
