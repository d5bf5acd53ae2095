"""The live view of a bus fleet: the master's twin view, its frames, and the viewer's runner."""

from __future__ import annotations

import json
import threading
import time

from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import ALARM_TOPIC, SimClock
from desim.fleet.emulator import FleetEmulator
from desim.fleet.loopback import Loopback
from desim.fleet.master import MasterCore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from web_viewer.bus import BusRunner, frame_of_view


def test_twin_view_becomes_a_frame():
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=30)
    lb = Loopback(sc, "greedy", 1)
    while not any(a.driving for a in lb.master.agvs):
        lb.step(1.0)
    view = json.loads(json.dumps(lb.master.twin_view()))  # what goes over the bus
    frame = frame_of_view(view, lb.master.station, sc.tasks.levels)
    assert len(frame.robots) == sc.robots.count and frame.t == lb.t
    moving = [r for r in frame.robots if r.status == "travelling"]
    assert moving and all(len(r.path) >= 2 for r in moving)
    for r, agv in zip(frame.robots, lb.emulator.agvs, strict=True):
        assert abs(r.x - agv.x) < 1.0 and abs(r.y - agv.y) < 1.0
    assert {t.id for t in frame.tasks} == set(lb.master.tasks)
    assert frame.metrics.generated == lb.master.counts["generated"]


def test_bus_runner_follows_the_master_and_raises_alarms(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=10)
    station = build_station(sc)
    addr = BrokerAddress.parse(mosquitto.url)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    master = MasterNode(MasterCore(sc, pol, 1, SimClock(30), station=station), addr)
    emu = EmulatorNode(FleetEmulator(sc, 1, SimClock(30), station=station), addr)
    runner = BusRunner(sc, mosquitto.url, station=station)
    frames = []
    runner.subscribe(frames.append)
    runner.start()
    rec = Recorder(mosquitto.url, topics=(ALARM_TOPIC,))
    t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 60,), daemon=True)
    t.start()
    done = {}
    m = threading.Thread(target=lambda: done.update(master.run(sc.horizon.horizon_s)), daemon=True)
    m.start()
    deadline = time.monotonic() + 15
    while len(frames) < 5 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert runner.raise_alarm(3).result(5) == 3
    m.join(60)
    emu.stop()
    t.join(15)
    runner.stop()
    rec.close()
    assert len(frames) >= 5 and len(frames[-1].robots) == sc.robots.count
    assert frames[-1].t > frames[0].t
    assert [json.loads(p)["point"] for _, p in rec.messages] == [3]
    assert done["counts"]["alarms"] == 1  # the master took the viewer's alarm
