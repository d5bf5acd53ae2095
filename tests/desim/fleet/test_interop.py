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
SPEED = 10.0


@pytest.mark.slow
def test_master_drives_vda_5050_lib_agvs(mosquitto):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not on the PATH: the vda-5050-lib interoperability test needs Node.js")
    assert (HERE / "node_modules" / "vda-5050-lib").is_dir(), (
        f"vda-5050-lib is not installed: run 'npm install --prefix {HERE}' (as .ci/run does)"
    )
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20, robots=2)
    station = build_station(sc)
    agvs = []
    for i in range(2):
        dock = station.docks[i % len(station.docks)]
        x, y = station.grid.cell_center_xy(dock)
        agvs.append({"serial": f"agv{i}", "x": x, "y": y, "node": f"c{dock[0]}-{dock[1]}"})
    spec = {"manufacturer": "gastwin", "agvs": agvs, "mapId": MAP_ID, "speed": sc.robots.speed_mps}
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
        core = MasterCore(sc, pol, 1, SimClock(SPEED), station=station, stale_s=120.0)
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
    assert s["rejected"] == {}, s  # and every state it sent parsed
    msgs = rec.decoded()
    sent = [(t, m) for t, m in msgs if t.endswith(("/order", "/instantActions"))]
    assert sent and _schema_invalid(sent) == []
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
