"""Interoperability, the other direction: vda-5050-lib's master controller (Siemens, npm, MIT;
``interop/master.js``) drives gastwin's emulated AGVs (``python -m desim.fleet emulate``) over
Mosquitto: an order per AGV along a path of the station, an order update stitched onto it
while it runs, inspections at both ends. The library validates every state it receives
against the VDA 5050 2.0 schemas; gastwin's emulator must be an AGV a master it did not write
can drive."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from desim.fleet.common import MAP_ID, path_to
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env, _schema_invalid
from tests.desim.fleet.test_interop import HERE, lib_node

SPEED = 10.0


def _route(station, xy, cell):
    grid = station.grid
    out = []
    for x, y in path_to(station, xy, cell).waypoints:
        r, c = grid.cell_at_xy(float(x), float(y))
        out.append({"nodeId": f"c{r}-{c}", "x": float(x), "y": float(y)})
    return out


def _routes(station, n):
    """For AGV i at its dock: a route of at least three nodes to a point, and from there an
    update of at least two to another point."""
    grid, points = station.grid, station.points
    agvs = []
    for i in range(n):
        dock = station.docks[i % len(station.docks)]
        xy = grid.cell_center_xy(dock)
        route = next(
            r
            for p in points[i::n]
            if len(r := _route(station, xy, p.cell)) >= 3 and r[-1]["nodeId"] != r[0]["nodeId"]
        )
        end = (route[-1]["x"], route[-1]["y"])
        update = next(u[1:] for p in points[::-1] if len(u := _route(station, end, p.cell)) >= 2)
        agvs.append({"serial": f"agv{i}", "route": route, "update": update})
    return agvs


@pytest.mark.slow
def test_vda_5050_lib_master_drives_gastwins_emulated_agvs(mosquitto):
    node = lib_node()
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20, robots=2)
    station = build_station(sc)
    agvs = _routes(station, 2)
    rec = Recorder(mosquitto.url)
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "emulate",
            "--broker",
            mosquitto.url,
            "--scenario",
            "gas_station",
            "--robots",
            "2",
            "--horizon-slots",
            "20",
            "--seed",
            "1",
            "--speed",
            str(SPEED),
            "--set",
            "faults.mtbf_s=null",
        ],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 30
        while {t for t, _ in rec.decoded() if t.endswith("/state")} != {
            f"uagv/v2/gastwin/agv{i}/state" for i in range(2)
        }:
            assert emu.poll() is None, emu.stderr.read()[-2000:]
            assert time.monotonic() < end, "the emulator published no states"
            time.sleep(0.1)
        spec = {
            "manufacturer": "gastwin",
            "mapId": MAP_ID,
            "serviceTime": 20,
            "agvs": agvs,
            "timeoutMs": 90_000,
        }
        done = subprocess.run(
            [node, str(HERE / "master.js"), mosquitto.url, json.dumps(spec)],
            cwd=HERE,
            capture_output=True,
            text=True,
            timeout=150,
        )
    finally:
        emu.terminate()
        emu.wait(20)
        rec.close()
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["outcome"] == "done", out
    assert out["dropped"] == [] and out["states"] > 10, out  # every state passed its checks
    for a in agvs:
        r = out["agvs"][a["serial"]]
        s = a["serial"]
        # accepted (no error), both parts traversed node by node, both inspections FINISHED
        assert r["processed"][-1] == {
            "error": None,
            "byCancelation": False,
            "active": False,
            "orderUpdateId": 1,
        }, r
        want = [n["nodeId"] for n in a["route"]] + [n["nodeId"] for n in a["update"]]
        assert [n for n, _ in r["nodes"]] == want, r["nodes"]
        assert [q for _, q in r["nodes"]] == list(range(0, 2 * len(want), 2))
        assert r["actions"] == {f"lib-{s}-inspect-1": "FINISHED", f"lib-{s}-inspect-2": "FINISHED"}
    msgs = rec.decoded()
    assert _schema_invalid(msgs) == []
    errors = [e for t, m in msgs if t.endswith("/state") for e in m["errors"]]
    assert errors == [], errors[:3]


@pytest.mark.slow
def test_vda_5050_lib_agvs_take_gastwins_order_updates(mosquitto):
    """The first direction with order updates on: gastwin's master appends each AGV's next
    task to its running order, and two vda-5050-lib AGVs (which validate every order and
    check that an update's base starts at their base's end) take every update, drive on and
    finish its inspection."""
    from desim.fleet.bus import BrokerAddress, MasterNode
    from desim.fleet.common import SimClock
    from desim.fleet.master import MasterCore
    from desim.policy import make_policy
    from tests.desim.fleet.test_interop import SPEED as LIB_SPEED
    from tests.desim.fleet.test_interop import _lib_agv

    node = lib_node()
    sc = with_run_options(load_scenario("gas_station_heavy"), horizon_slots=15, robots=2)
    station = build_station(sc)
    rec = Recorder(mosquitto.url)
    procs = []
    try:
        for i in range(2):
            dock = station.docks[i % len(station.docks)]
            x, y = station.grid.cell_center_xy(dock)
            procs.append(
                _lib_agv(node, mosquitto.url, f"agv{i}", x, y, f"c{dock[0]}-{dock[1]}", sc)
            )
        pol = make_policy("nearest", sc)
        pol.reset(1)
        core = MasterCore(
            sc, pol, 1, SimClock(LIB_SPEED), station=station, stale_s=120.0, order_updates=True
        )
        s = MasterNode(core, BrokerAddress.parse(mosquitto.url)).run(sc.horizon.horizon_s)
    finally:
        for p in procs:
            p.terminate()
            p.wait(20)
        rec.close()
    c = s["counts"]
    assert s["accounted"] and s["rejected"] == {}, s
    assert c.get("order_updates", 0) >= 2, c
    assert c.get("updates_rejected", 0) == 0 and c.get("orders_rejected", 0) == 0, c
    msgs = rec.decoded()
    sent = [(t, m) for t, m in msgs if t.endswith(("/order", "/instantActions"))]
    assert _schema_invalid(sent) == []
    updates = {(m["orderId"], m["orderUpdateId"]) for t, m in sent if m.get("orderUpdateId")}
    shown = {
        (m["orderId"], m["orderUpdateId"])
        for t, m in msgs
        if t.endswith("/state") and m["orderUpdateId"]
    }
    assert updates and updates <= shown, (updates, shown)  # the library took every update
    update_actions = {
        a["actionId"]
        for t, m in sent
        if t.endswith("/order") and m["orderUpdateId"]
        for n in m["nodes"]
        for a in n["actions"]
    }
    finished = {
        a["actionId"]
        for t, m in msgs
        if t.endswith("/state")
        for a in m["actionStates"]
        if a["actionStatus"] == "FINISHED"
    }
    assert len(update_actions & finished) >= 2, (update_actions, finished)
    errors = [e for t, m in msgs if t.endswith("/state") for e in m["errors"]]
    assert [e for e in errors if "order" in e["errorType"].lower()] == [], errors[:3]


def test_the_emulators_reach_is_a_uint32():
    """VDA 5050 2.0 gives ``batteryState.reach`` in metres as a uint32 (2.1's schema: an
    integer): vda5050-sdk's master (PyPI) refused every state of the emulator while it sent
    a float."""
    from desim.fleet.common import SimClock
    from desim.fleet.emulator import FleetEmulator

    sc = with_run_options(load_scenario("gas_station"), robots=1, horizon_slots=1)
    emu = FleetEmulator(sc, 1, SimClock(1.0))
    emu.agvs[0].battery_wh = 123.456
    reach = json.loads(emu.step(1.0)[0].payload)["batteryState"]["reach"]
    assert isinstance(reach, int)
    assert reach == int(emu.agvs[0].battery_wh / sc.robots.move_wh_per_m) > 0
