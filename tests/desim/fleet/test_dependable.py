"""The master as a dependable service (issue 25): each defect's regression test, over a real
Mosquitto on a free loopback port, with the invariant "a task is held by at most one AGV"
checked after every message the master handles."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime

import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode, make_client
from desim.fleet.common import ALARM_TOPIC, SimClock, topic
from desim.fleet.emulator import FleetEmulator
from desim.fleet.master import MasterCore
from desim.fleet.messages import parse_timestamp
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides, with_run_options
from desim.station import build_station
from desim.testing import forged_state
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env


def _double_held(core) -> dict:
    """Tasks held by more than one connected AGV (the twin's task, or the task's robot)."""
    held: dict[int, set[int]] = {}
    for a in core.agvs:
        if a.task is not None and not a.fault:
            held.setdefault(a.task, set()).add(a.index)
    for t in core.tasks.values():
        if t.robot is not None and not core.agvs[t.robot].fault:
            held.setdefault(t.id, set()).add(t.robot)
    return {k: v for k, v in held.items() if len(v) > 1}


class Rig:
    """Emulator and master on one broker, in this process; ``run`` returns the summary (or
    raises what the master raised). Every message the master handles is followed by the
    invariant's check; its violations are kept."""

    def __init__(self, sc, seed, url, speed, fleet=None, **master_kwargs):
        self.sc, self.speed = sc, speed
        station = build_station(sc)
        pol = make_policy("greedy", sc)
        pol.reset(seed)
        addr = BrokerAddress.parse(url)
        epoch = datetime.now(UTC)
        self.clock = SimClock(speed, epoch)
        self.emu = EmulatorNode(
            FleetEmulator(sc, seed, SimClock(speed, epoch), station=station, fleet=fleet), addr
        )
        self.core = MasterCore(
            sc, pol, seed, self.clock, station=station, fleet=fleet, **master_kwargs
        )
        self.master = MasterNode(self.core, addr)
        self.violations: list[tuple[str, dict]] = []
        receive = self.core.receive

        def checked(topic_, payload, wall=None):
            out = receive(topic_, payload, wall)
            bad = _double_held(self.core)
            if bad:
                self.violations.append((topic_, bad))
            return out

        self.core.receive = checked  # type: ignore[method-assign]

    def run(self, during=None, horizon_s=None):
        horizon_s = self.sc.horizon.horizon_s if horizon_s is None else horizon_s
        t = threading.Thread(target=self.emu.run, args=(horizon_s + 3 * self.speed,), daemon=True)
        t.start()
        if during is not None:
            threading.Thread(target=during, daemon=True).start()
        try:
            return self.master.run(horizon_s)
        finally:
            self.emu.stop()
            t.join(15)


def _rogue(url: str):
    addr = BrokerAddress.parse(url)
    c = make_client(addr, f"rogue-{time.monotonic_ns()}")
    c.connect(addr.host, addr.port)
    c.loop_start()
    return c


def _state(serial: str, x: float, y: float, header_id: int, **extra) -> bytes:
    return forged_state(serial, x, y, header_id, **extra)


def _wait_until(pred, timeout_s=60.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


# ---------------------------------------------------------------------- defect 1
@pytest.mark.slow
def test_implausible_positions_are_refused_and_the_master_goes_on(mosquitto):
    """A state off the grid (x = y = 500 passes the 10x-extent box) or deep in a blocked cell
    is refused and counted; one near a free cell snaps to it; the AGV is not dispatched from
    there; the run ends with its summary. Today: IndexError / 'no path', exit 1."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=15)
    rig = Rig(sc, 1, mosquitto.url, speed=60)
    grid = rig.core.station.grid
    h, w = grid.passable.shape
    deep = [
        (r, c)
        for r in range(1, h - 1)
        for c in range(1, w - 1)
        if not grid.passable[r - 1 : r + 2, c - 1 : c + 2].any()
    ]
    edge = next(
        (r, c)
        for r in range(1, h - 1)
        for c in range(1, w - 1)
        if not grid.passable[r, c] and grid.passable[r, c + 1]
    )

    def forge():
        c = _rogue(mosquitto.url)
        time.sleep(2.0)
        t = topic("gastwin", "agv1", "state")
        ex, ey = (edge[1] + 0.9) * grid.cell_m, (edge[0] + 0.5) * grid.cell_m
        for i in range(30):
            c.publish(t, _state("agv1", 500.0, 500.0, 10**6 + 3 * i), qos=1).wait_for_publish(5)
            if deep:
                x, y = grid.cell_center_xy(deep[i % len(deep)])
                c.publish(t, _state("agv1", x, y, 10**6 + 3 * i + 1), qos=1).wait_for_publish(5)
            c.publish(
                topic("gastwin", "agv2", "state"), _state("agv2", ex, ey, 10**6 + 3 * i + 2), qos=1
            ).wait_for_publish(5)
            time.sleep(0.1)
        c.disconnect()
        c.loop_stop()

    s = rig.run(during=forge)
    assert s["accounted"], s
    assert s["rejected"].get("position_off_map", 0) >= 25, s["rejected"]
    if deep:
        assert s["rejected"].get("position_blocked", 0) >= 25, s["rejected"]
    assert s["counts"].get("position_snapped", 0) >= 25, s["counts"]
    assert s["counts"].get("dispatch_errors", 0) == 0 and s["counts"].get("handler_errors", 0) == 0
    assert s["counts"]["orders"] >= 1 and rig.violations == [], json.dumps(s)
    assert all(a.position_ok for a in rig.core.agvs)  # true states after the forged ones


# ---------------------------------------------------------------------- defect 2
@pytest.mark.slow
def test_an_agv_restarted_mid_order_is_not_sent_its_stale_order(mosquitto):
    """kill -9 of an AGV mid-order and a start where it stood: its will faults it, its task goes
    to another AGV; the restarted AGV reports no order, and the master does not send it the old
    one again (which it would reject with noRouteError); no task is held by two AGVs; the run
    ends with its summary. Today: 14 resends, then KeyError in _dispatch."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=10)
    rig = Rig(sc, 12, mosquitto.url, speed=30)
    rec = Recorder(mosquitto.url, topics=("uagv/#",))
    victim: list[str] = []

    def restart():
        def moving():
            for a in rig.core.agvs:
                e = rig.emu.emu._by_serial[a.serial]
                if a.order_kind == "task" and e.driving and e.distance_m > 3.0:
                    victim.append(a.serial)
                    return True
            return False

        assert _wait_until(moving, 60)
        rig.emu.restart_agv(victim[0])

    s = rig.run(during=restart)
    rec.close()
    assert victim and s["accounted"], s
    assert rig.violations == [], rig.violations[:3]
    sent: dict[str, int] = {}
    for t, m in rec.decoded():
        if t == topic("gastwin", victim[0], "order"):
            sent[m["orderId"]] = sent.get(m["orderId"], 0) + 1
    assert max(sent.values()) <= 1 + getattr(rig.core, "max_resends", 3), sent
    assert s["counts"].get("resent", 0) <= getattr(rig.core, "max_resends", 3), s["counts"]
    assert s["counts"]["fault_connectionbroken"] >= 1 and s["agvs"][victim[0]]["fault"] == ""


# ---------------------------------------------------------------------- defect 3
@pytest.mark.slow
def test_forged_rejections_do_not_make_an_order_storm(mosquitto):
    """Forged states of every AGV, 20 a second: each shows the AGV free somewhere else with an
    order error, so each order the master sends from there is rejected (by the forged state or
    the real AGV, which stands elsewhere). Every AGV backs off (growing, capped) and never gets
    more than ``max_orders_per_min`` orders in a minute. Today: an order storm (each
    rejection requeues a task, and a requeue clears every AGV's hold)."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=10)
    rig = Rig(sc, 13, mosquitto.url, speed=30.0)
    rec = Recorder(mosquitto.url, topics=("uagv/#",))
    station = rig.core.station
    spots = [station.grid.cell_center_xy(p.cell) for p in station.points]
    n = sc.robots.count

    def forge():
        c = _rogue(mosquitto.url)
        time.sleep(1.5)
        for i in range(400):
            serial = f"agv{i % n}"
            x, y = spots[(7 * i) % len(spots)]
            err = {
                "errorType": "orderError",
                "errorLevel": "WARNING",
                "errorDescription": f"no {i}",
            }
            c.publish(
                topic("gastwin", serial, "state"), _state(serial, x, y, 10**6 + i, errors=[err])
            )
            time.sleep(0.025)
        c.disconnect()
        c.loop_stop()

    s = rig.run(during=forge)
    rec.close()
    assert s["accounted"], s
    per_agv: dict[str, list[float]] = {}
    for t, m in rec.decoded():
        if t.endswith("/order"):
            per_agv.setdefault(m["serialNumber"], []).append(
                rig.clock.at(parse_timestamp(m["timestamp"]))
            )
    bound = getattr(rig.core, "max_orders_per_min", 6)
    for serial, times in per_agv.items():
        most = max(sum(1 for u in times if t0 <= u < t0 + 60.0) for t0 in times)
        assert most <= bound, (serial, most, len(times))
    assert rig.violations == []


# ---------------------------------------------------------------------- defect 4
@pytest.mark.slow
def test_a_refused_cancel_leaves_the_order_running_and_the_agv_busy(mosquitto):
    """An alarm preempts the only AGV's routine task, but the AGV refuses cancelOrder (a
    validationError, as vda-5050-lib 1.4 answers): the master sends it no order while it still
    runs its task, which it completes; the alarm is served after. Today: the twin's order is
    cleared at the cancel and new orders go to an AGV still RUNNING its inspection."""
    sc = with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=12),
        **{"tasks.preempt": True, "tasks.emergent.rate_per_min": 0.0, "robots.count": 1},
    )
    rig = Rig(sc, 14, mosquitto.url, speed=20)
    rig.emu.emu.agvs[0].refuse_instant = True
    rec = Recorder(mosquitto.url, topics=("uagv/#", "gastwin/v1/alarm"))
    old: list[int] = []

    def alarm():
        a = rig.core.agvs[0]

        def running():  # the AGV runs its routine task (its state shows the order)
            return (
                a.task is not None and a.order is not None and a.reported_order == a.order.orderId
            )

        assert _wait_until(running, 60)
        old.append(a.task)
        point = next(p.id for p in rig.core.station.points if p.id != rig.core.tasks[a.task].point)
        c = _rogue(mosquitto.url)
        c.publish(
            ALARM_TOPIC, json.dumps({"point": point, "kind": "alarm"}), qos=1
        ).wait_for_publish(5)
        c.disconnect()
        c.loop_stop()

    s = rig.run(during=alarm)
    rec.close()
    assert old and s["accounted"], s
    msgs = rec.decoded()
    i_cancel = next(i for i, (t, m) in enumerate(msgs) if t.endswith("/instantActions"))
    done = next(
        i
        for i, (t, m) in enumerate(msgs)
        if t.endswith("/state")
        and any(
            a["actionStatus"] == "FINISHED" and a["actionId"].endswith(f"-inspect-t{old[0]}")
            for a in m["actionStates"]
        )
    )
    assert done > i_cancel
    between = [m for t, m in msgs[i_cancel:done] if t.endswith("/order")]
    assert between == [], [m["orderId"] for m in between]
    assert old[0] in rig.core.completed
    assert s["counts"].get("cancels_refused", 0) >= 1 and s["counts"].get("preempted", 0) == 0
    assert rig.violations == []


# ---------------------------------------------------------------------- defect 6
def _cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "desim.fleet", *args],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=timeout,
    )


@pytest.mark.parametrize("command", ["master", "emulate"])
def test_no_broker_is_one_error_line_and_exit_2(command):
    """With no broker listening, master and emulate say so and exit 2 once the connect
    timeout (default 10 s) is over. Today: the whole horizon with 0 connections, exit 0."""
    r = _cli(
        command,
        "--broker",
        "mqtt://127.0.0.1:1",
        "--scenario",
        "gas_station",
        "--horizon-slots",
        "2",
        "--speed",
        "60",
        *(["--store", "off"] if command == "master" else []),
    )
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "127.0.0.1:1" in lines[0] and "Traceback" not in r.stderr


def test_wrong_password_is_one_error_line_and_exit_2():
    """A broker that refuses the credentials: one error line naming the reason, exit 2."""
    import shutil
    import tempfile
    from pathlib import Path

    if shutil.which("mosquitto") is None or shutil.which("mosquitto_passwd") is None:
        pytest.skip("mosquitto and mosquitto_passwd are not on the PATH")
    from desim.fleet.brokers import free_port, wait_for_port

    tmp = tempfile.TemporaryDirectory(prefix="gastwin-auth-")
    tmp_path = Path(tmp.name)
    pw = tmp_path / "passwd"
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(pw), "gastwin", "right"], check=True)
    # mosquitto started as root reads its files as user mosquitto
    tmp_path.chmod(0o755)
    pw.chmod(0o644)
    port = free_port()
    conf = tmp_path / "m.conf"
    conf.write_text(
        f"listener {port} 127.0.0.1\nallow_anonymous false\npassword_file {pw}\n"
        "persistence false\nlog_dest none\n",
        encoding="utf-8",
    )
    proc = subprocess.Popen(["mosquitto", "-c", str(conf)], stderr=subprocess.DEVNULL)
    try:
        assert wait_for_port(port)
        r = _cli(
            "master",
            "--broker",
            f"mqtt://127.0.0.1:{port}",
            "--username",
            "gastwin",
            "--password",
            "wrong",
            "--scenario",
            "gas_station",
            "--horizon-slots",
            "2",
            "--speed",
            "60",
            "--store",
            "off",
        )
    finally:
        proc.terminate()
        proc.wait(5)
        tmp.cleanup()
    assert r.returncode == 2, (r.returncode, r.stderr[-500:])
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and "authoris" in lines[0].lower().replace("z", "s"), lines


@pytest.mark.slow
def test_verbose_logs_rejections_and_faults_one_line_each(mosquitto, caplog):
    """-v: each rejected order, fault, recovery, refused message and back-off is one log line
    naming the AGV."""
    import logging

    caplog.set_level(logging.INFO, logger="desim.fleet")
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=4)
    rig = Rig(sc, 15, mosquitto.url, speed=30)

    def forge():
        c = _rogue(mosquitto.url)
        time.sleep(1.0)
        c.publish(
            topic("gastwin", "agv2", "state"), _state("agv2", 500, 500, 10**6), qos=1
        ).wait_for_publish(5)
        time.sleep(0.5)
        rig.emu.restart_agv("agv3")
        c.disconnect()
        c.loop_stop()

    rig.run(during=forge)
    text = [r.getMessage() for r in caplog.records if r.name == "desim.fleet"]
    assert any(t.startswith("agv2: position_off_map") for t in text), text
    assert any(t.startswith("agv3: fault connectionbroken") for t in text), text
    assert any(t.startswith("agv3: recovered") for t in text), text
    assert all("\n" not in t for t in text)
    assert not math.isnan(rig.core.agvs[2].x)


# ---------------------------------------------------------------------- defect 5
@pytest.mark.slow
def test_a_five_megabyte_state_is_refused_unparsed_and_nothing_stalls(mosquitto):
    """A 5.4 MB state (900k duplicate keys) is refused before parsing (``oversized``): the
    master is not disconnected for missed keep-alives and no AGV goes stale. Today: 7.7 s of
    parsing, a broker disconnect, every AGV stale-faulted."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=6)
    rig = Rig(sc, 16, mosquitto.url, speed=30, stale_s=60.0)
    body = _state("agv0", 1.0, 1.0, 10**6)
    payload = b'{"a":0,' + b'"a":0,' * 900_000 + body[1:]
    assert len(payload) > 5_000_000

    def flood():
        c = _rogue(mosquitto.url)
        time.sleep(2.0)
        c.publish(topic("gastwin", "agv0", "state"), payload, qos=1).wait_for_publish(30)
        c.disconnect()
        c.loop_stop()

    s = rig.run(during=flood)
    assert s["rejected"].get("oversized", 0) == 1, s["rejected"]
    assert s["counts"]["broker_connects"] == 1, s["counts"]
    assert s["counts"].get("fault_stale", 0) == 0 and s["counts"].get("faults", 0) == 0
    assert s["accounted"] and rig.violations == []


# ---------------------------------------------------------------------- defect 7
def test_alarms_published_while_the_master_is_away_are_kept_and_not_doubled(mosquitto):
    """The master's persistent session (fixed client id, clean start off, a session expiry):
    alarms published at QoS 1 while it is away reach it when it is back; one delivered twice
    (the same id) is one task. Today: a random client id and a clean session, alarms lost."""
    sc = with_overrides(
        with_run_options(load_scenario("gas_station"), horizon_slots=6),
        **{"tasks.emergent.rate_per_min": 0.0},
    )
    station = build_station(sc)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    core = MasterCore(sc, pol, 1, SimClock(30.0), station=station)
    addr = BrokerAddress.parse(mosquitto.url)
    first = MasterNode(core, addr, client_id="gastwin-master-test")
    first.run(30.0)  # connects, subscribes, leaves (its session stays on the broker)
    c = _rogue(mosquitto.url)
    for i, aid in enumerate(["a1", "a2", "a3", "a1"]):
        alarm = {"id": aid, "point": 1 + i % 3, "kind": "alarm", "deadline_s": 600}
        c.publish(ALARM_TOPIC, json.dumps(alarm), qos=1).wait_for_publish(5)
    c.disconnect()
    c.loop_stop()
    second = MasterNode(core, addr, client_id="gastwin-master-test")
    second.run(core.now + 60.0)
    assert core.counts["alarms"] == 3 and core.ignored["duplicate_alarm"] == 1, (
        core.counts,
        core.ignored,
    )
