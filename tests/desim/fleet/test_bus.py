"""The fleet bus over a real broker (Mosquitto on loopback)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import ALARM_TOPIC, SimClock, topic
from desim.fleet.emulator import FleetEmulator
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp
from desim.fleet.schema import schema_errors
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.sim import Simulation
from desim.station import build_station
from desim.testing import forged_state_dict
from tests.desim.fleet.conftest import Recorder

ROOT = Path(__file__).resolve().parents[3]


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def _in_process(sc, seed):
    sim = Simulation(sc, seed)
    pol = make_policy("greedy", sc)
    pol.reset(seed)
    return sim.run(pol).metrics().completion_pct


def _schema_invalid(messages):
    bad = []
    for t, data in messages:
        if not t.startswith("uagv/"):  # gastwin's own topics (alarms, the twin's view)
            continue
        errors = schema_errors(t.rsplit("/", 1)[1], data)
        if errors:
            bad.append((t, errors))
    return bad


def _nodes(sc, seed, url, speed, drop=0.0, duplicate=0.0, stale_s=60.0):
    station = build_station(sc)
    pol = make_policy("greedy", sc)
    pol.reset(seed)
    addr = BrokerAddress.parse(url)
    epoch = datetime.now(UTC)  # one simulated clock for both sides
    emu = EmulatorNode(
        FleetEmulator(
            sc, seed, SimClock(speed, epoch), station=station, drop=drop, duplicate=duplicate
        ),
        addr,
    )
    core = MasterCore(sc, pol, seed, SimClock(speed, epoch), station=station, stale_s=stale_s)
    return emu, MasterNode(core, addr)


def _run(emu, master, horizon_s, speed, during=None):
    t = threading.Thread(target=emu.run, args=(horizon_s + 3 * speed,), daemon=True)
    t.start()
    if during is not None:
        threading.Thread(target=during, daemon=True).start()
    summary = master.run(horizon_s)
    emu.stop()
    t.join(15)
    return summary


def test_short_run_over_mosquitto_is_valid_and_accounted(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=15)
    rec = Recorder(mosquitto.url)
    emu, master = _nodes(sc, 1, mosquitto.url, speed=60)
    s = _run(emu, master, sc.horizon.horizon_s, 60)
    rec.close()
    assert s["accounted"] and s["counts"]["states"] > 100 and s["rejected"] == {}
    msgs = rec.decoded()
    subs = {t.rsplit("/", 1)[1] for t, _ in msgs}
    assert {"state", "connection", "order"} <= subs
    assert _schema_invalid(msgs) == []


def test_cli_bad_broker_is_one_error_line():
    r = subprocess.run(
        [sys.executable, "-m", "desim.fleet", "master", "--broker", "ftp://x:1"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert (
        r.returncode == 2
        and r.stderr.strip().startswith("error: --broker")
        and "Traceback" not in r.stderr
    )
    r = subprocess.run(
        [sys.executable, "-m", "desim.fleet", "demo", "--policy", "nosuch"],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "nosuch" in r.stderr


def test_demo_with_amqtt_broker():
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "demo",
            "--broker-kind",
            "amqtt",
            "--scenario",
            "gas_station",
            "--policy",
            "greedy",
            "--horizon-slots",
            "10",
            "--speed",
            "60",
            "--json",
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["broker"] == "amqtt" and s["accounted"] and s["counts"]["states"] > 50


@pytest.mark.slow
def test_demo_on_amqtt_completes_as_the_in_process_plant():
    """The embedded broker users without Mosquitto get: the demo completes within 5 points of
    the in-process run of the same seed (60 slots at speed 60; issue 25: it used to crash with
    KeyError or complete nothing)."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=60)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "demo",
            "--broker-kind",
            "amqtt",
            "--scenario",
            "gas_station",
            "--policy",
            "greedy",
            "--horizon-slots",
            "60",
            "--speed",
            "60",
            "--seed",
            "1",
            "--json",
        ],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["broker"] == "amqtt" and s["accounted"], s
    assert s["counts"].get("handler_errors", 0) == 0 and s["counts"].get("tick_errors", 0) == 0
    assert abs(s["completion_pct"] - _in_process(sc, 1)) <= 5.0, s


@pytest.mark.slow
def test_acceptance_four_agvs_sixty_minutes_speed_30(mosquitto):
    """The issue's acceptance run, through the command line: emulator and master as two
    processes on Mosquitto; every task accounted, completion within 5 points of the in-process
    plant, twin position error p95 <= 1 m, every message on the bus schema-valid."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=60)
    rec = Recorder(mosquitto.url)
    epoch = iso_timestamp(datetime.now(UTC) + timedelta(seconds=8))  # both processes up by then
    common = [
        "--epoch",
        epoch,
        "--broker",
        mosquitto.url,
        "--scenario",
        "gas_station",
        "--seed",
        "1",
        "--speed",
        "30",
        "--horizon-slots",
        "60",
    ]
    emu = subprocess.Popen(
        [sys.executable, "-m", "desim.fleet", "emulate", *common],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    master = subprocess.run(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "master",
            *common,
            "--policy",
            "greedy",
            "--json",
            "--store",
            "off",
        ],
        env=_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )
    emu.wait(120)
    rec.close()
    assert master.returncode == 0, master.stderr
    s = json.loads(master.stdout)
    assert s["accounted"] and s["generated"] >= 10
    assert abs(s["completion_pct"] - _in_process(sc, 1)) <= 5.0, s
    assert s["position_err_m_p95"] <= 1.0 and s["position_err_m_p95_moving"] <= 1.0
    assert s["rejected"] == {}
    msgs = rec.decoded()
    assert len(msgs) > 5000 and _schema_invalid(msgs) == []


@pytest.mark.slow
def test_broker_restart_mid_run(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=40)
    emu, master = _nodes(sc, 2, mosquitto.url, speed=30)
    s = _run(
        emu,
        master,
        sc.horizon.horizon_s,
        30,
        during=lambda: (time.sleep(25), mosquitto.restart(1.5)),
    )
    assert s["accounted"], s
    assert s["counts"]["broker_connects"] >= 2 and emu.connects >= 2 * sc.robots.count
    assert s["counts"]["states"] > 1000
    assert abs(s["completion_pct"] - _in_process(sc, 2)) <= 15.0, s


@pytest.mark.slow
def test_lossy_emulator_ten_percent_dropped_five_duplicated(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=40)
    emu, master = _nodes(sc, 2, mosquitto.url, speed=30, drop=0.1, duplicate=0.05)
    s = _run(emu, master, sc.horizon.horizon_s, 30)
    e = emu.emu.counts
    assert s["accounted"], s
    assert e["dropped_out"] > 100 and e["duplicated"] > 50
    assert s["ignored"]["duplicate"] >= 0.9 * e["duplicated"]
    if e["dropped_in"]:
        assert s["counts"]["resent"] >= 1


@pytest.mark.slow
def test_thousand_fuzzed_messages_on_the_bus(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=10)
    emu, master = _nodes(sc, 3, mosquitto.url, speed=20)
    from desim.fleet.bus import make_client

    def fuzz():
        time.sleep(2)
        c = make_client(BrokerAddress.parse(mosquitto.url), "fuzzer")
        c.connect("127.0.0.1", mosquitto.port)
        c.loop_start()
        rng = np.random.default_rng(1)
        junk = [None, "x", -1, 10**40, 1e308, [], {}, True, "9" * 300]
        base = forged_state_dict(
            "agv1", 1.0, 1.0, 0, timestamp="2026-01-01T00:00:00.000Z",
            batteryState={"batteryCharge": 50, "charging": False},
        )  # fmt: skip
        for i in range(1000):
            kind = i % 5
            serial = "agv1" if i % 7 else f"ghost{i}"
            t = topic("gastwin", serial, "state")
            if kind == 0:
                payload = bytes(rng.integers(0, 256, size=20, dtype=np.uint8))
            else:
                msg = json.loads(json.dumps(base))
                keys = list(msg)
                if kind == 1:
                    msg.pop(keys[int(rng.integers(len(keys)))])
                elif kind == 2:
                    msg[keys[int(rng.integers(len(keys)))]] = junk[int(rng.integers(len(junk)))]
                elif kind == 3:
                    msg["agvPosition"]["x"] = 1e300
                else:
                    t = ALARM_TOPIC
                    msg = {"point": junk[int(rng.integers(len(junk)))]}
                payload = json.dumps(msg).encode()
            c.publish(t, payload, qos=1).wait_for_publish(5)
        c.disconnect()
        c.loop_stop()

    s = _run(emu, master, sc.horizon.horizon_s, 20, during=fuzz)
    assert s["accounted"]
    bad = sum(s["rejected"].values()) + sum(s["ignored"].values())
    assert bad >= 1000 * 0.85, (
        s["rejected"],
        s["ignored"],
    )  # the rest: stale-by-timestamp states, ignored
    assert s["counts"]["states"] > 100


@pytest.mark.slow
def test_broken_connection_sends_the_last_will_and_the_agv_recovers(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20)
    emu, master = _nodes(sc, 4, mosquitto.url, speed=30)

    def breaks():
        time.sleep(8)
        emu.disconnect_agv("agv1")
        time.sleep(8)
        emu.disconnect_agv("agv1")  # a second break is news too (a fresh will each time)

    s = _run(emu, master, sc.horizon.horizon_s, 30, during=breaks)
    assert s["accounted"], s
    assert s["counts"]["fault_connectionbroken"] == 2, s["counts"]
    assert s["counts"]["reconnects"] >= 2 and s["agvs"]["agv1"]["fault"] == ""
