"""Factsheets and visualization (desim/fleet/factsheet.py): an AGV's own speed and battery
capacity in the twin, and its position at a higher rate, checked as a state's."""

from __future__ import annotations

import json
import math
import threading

from desim.fleet.bus import BrokerAddress, make_client
from desim.fleet.common import MAP_ID, topic
from desim.fleet.loopback import Loopback
from desim.fleet.messages import iso_timestamp
from desim.scenario import load_scenario, with_run_options
from tests.desim.fleet.test_bus import _nodes, _run


def _loop(slots=20, name="gas_station_heavy"):
    sc = with_run_options(load_scenario(name), horizon_slots=slots)
    return sc, Loopback(sc, "greedy", 1)


def _factsheet(loop, serial, speed=None, capacity=None, header=0, **extra) -> bytes:
    doc = {
        "headerId": header,
        "timestamp": iso_timestamp(loop.clock.wall(loop.t)),
        "version": "2.0.0",
        "manufacturer": "gastwin",
        "serialNumber": serial,
        "typeSpecification": {
            "seriesName": "inspector",
            "agvKinematic": "DIFF",
            "agvClass": "CARRIER",
            "maxLoadMass": 0,
            "localizationTypes": ["NATURAL"],
            "navigationTypes": ["AUTONOMOUS"],
        },
        "physicalParameters": {
            "speedMin": 0.1,
            "speedMax": speed,
            "accelerationMax": 1,
            "decelerationMax": 1,
            "heightMax": 1,
            "width": 0.6,
            "length": 0.9,
        },
        **extra,
    }
    if capacity is not None:
        doc["typeSpecification"]["batteryCapacityWh"] = capacity
    return json.dumps(doc).encode()


def _vis(loop, serial, x, y, header, t=None) -> bytes:
    return json.dumps(
        {
            "headerId": header,
            "timestamp": iso_timestamp(loop.clock.wall(loop.t if t is None else t)),
            "version": "2.0.0",
            "manufacturer": "gastwin",
            "serialNumber": serial,
            "agvPosition": {
                "x": x,
                "y": y,
                "theta": 0.0,
                "mapId": MAP_ID,
                "positionInitialized": True,
            },
        }
    ).encode()


def test_the_factsheet_gives_the_twin_the_agvs_own_speed_and_battery_capacity():
    sc, loop = _loop()
    m = loop.master
    fast = 2.0 * sc.robots.speed_mps
    cap = 3.0 * sc.robots.battery_wh
    m.receive(topic("gastwin", "agv1", "factsheet"), _factsheet(loop, "agv1", fast, cap))
    assert (m.agvs[1].speed_mps, m.agvs[1].battery_cap_wh) == (fast, cap)
    assert m.agvs[0].speed_mps is None and m.counts["factsheets"] == 1
    loop.step(1.0)
    # the battery reported in % is a share of the factsheet's capacity: the emulated AGVs
    # have the scenario's battery, so the same % is three times the Wh
    pct = [m.agvs[i].battery_wh / c for i, c in ((0, sc.robots.battery_wh), (1, cap))]
    assert 0.9 < pct[0] <= 1.0 and math.isclose(pct[0], pct[1], rel_tol=1e-6), pct
    # between reports the twin drives it at twice the speed of the others
    gains = {}
    while len(gains) < 2:
        loop.step(1.0)
        assert loop.t < sc.horizon.horizon_s
        for a in m.agvs[:2]:
            if a.driving and a.path is not None and a.index not in gains:
                x0, y0 = m.predict_xy(a, a.t_state)
                x1, y1 = m.predict_xy(a, a.t_state + 0.5)
                gains[a.index] = math.hypot(x1 - x0, y1 - y0)
    assert gains[0] > 0 and math.isclose(gains[1], 2.0 * gains[0], rel_tol=1e-6), gains


def test_a_bad_factsheet_is_refused_and_counted():
    sc, loop = _loop()
    m = loop.master
    for payload in (
        _factsheet(loop, "agv0", -1.0),
        _factsheet(loop, "agv0", 1.0, capacity=float("nan")),
        _factsheet(loop, "agv0", None),  # speedMax is required
        b"{not json",
    ):
        m.receive(topic("gastwin", "agv0", "factsheet"), payload)
    assert m.agvs[0].speed_mps is None and m.agvs[0].battery_cap_wh is None
    assert sum(m.rejected.values()) == 4 and m.rejected["factsheet"] == 2, m.rejected
    assert m.counts.get("factsheets", 0) == 0


def test_visualization_moves_the_twin_with_the_checks_of_a_state():
    sc, loop = _loop()
    m = loop.master
    vt = topic("gastwin", "agv0", "visualization")
    m.receive(vt, _vis(loop, "agv0", 5.5, 5.5, 0))  # before any state: nothing to move
    assert not m.agvs[0].seen and m.counts.get("visualizations", 0) == 0
    loop.step(1.0)
    a = m.agvs[0]
    grid = m.station.grid
    free = [(r, c) for r in range(grid.height) for c in range(grid.width) if grid.passable[r, c]]
    blocked = next(
        (r, c) for r in range(grid.height) for c in range(grid.width) if not grid.passable[r, c]
    )
    x, y = grid.cell_center_xy(free[len(free) // 2])
    m.receive(vt, _vis(loop, "agv0", x, y, 1))
    assert (a.x, a.y, a.t_pos) == (x, y, loop.t) and m.counts["visualizations"] == 1
    bx, by = grid.cell_center_xy(blocked)
    m.receive(vt, _vis(loop, "agv0", bx, by, 2))  # inside an obstacle: refused
    m.receive(vt, _vis(loop, "agv0", 1e9, 0.0, 3))  # implausible
    m.receive(vt, _vis(loop, "agv0", -5.0 * grid.cell_m, y, 4))  # off the map
    m.receive(vt, _vis(loop, "agv0", x, y, 1))  # the same again: a duplicate
    assert (a.x, a.y) == (x, y)
    assert m.rejected["position_blocked"] == 1 and m.rejected["implausible"] == 1
    assert m.rejected["position_off_map"] == 1 and m.ignored["duplicate"] == 1
    assert not a.position_ok  # as after such a state: no dispatch until a plausible one
    loop.step(1.0)  # the next state brings the position (and the dispatch) back
    assert a.position_ok and a.t_pos == a.t_state == loop.t


def test_the_master_reads_a_retained_factsheet_over_mosquitto(mosquitto):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=5)
    emu, master = _nodes(sc, 1, mosquitto.url, speed=60)
    _, loop = _loop()
    c = make_client(BrokerAddress.parse(mosquitto.url), "factsheet-publisher")
    c.connect("127.0.0.1", BrokerAddress.parse(mosquitto.url).port)
    c.loop_start()
    c.publish(
        topic("gastwin", "agv2", "factsheet"),
        _factsheet(loop, "agv2", 1.7, 1234.0),
        qos=1,
        retain=True,
    ).wait_for_publish(5)
    c.disconnect()
    c.loop_stop()
    done = threading.Event()
    s = _run(emu, master, sc.horizon.horizon_s, 60, during=done.set)
    a = master.core.agvs[2]
    assert (a.speed_mps, a.battery_cap_wh) == (1.7, 1234.0), s["counts"]
    assert s["counts"]["factsheets"] == 1 and s["rejected"] == {}
