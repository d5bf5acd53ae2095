"""AGV identity (issue 28): a site's AGVs by their own manufacturer and serial number, on its
own map and map frame (``--fleet``), and the master's checks of who sent what: a state whose
header names another vehicle than its topic, a state on another map, an AGV not in the fleet,
a FINISHED the master never asked for, a forged last will: each refused and counted."""

from __future__ import annotations

import json
import logging
import math
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta

import pytest

from desim.fleet.common import topic
from desim.fleet.fleetfile import load_fleet, parse_fleet
from desim.fleet.loopback import Loopback
from desim.fleet.messages import iso_timestamp
from desim.scenario import load_scenario, with_run_options
from desim.testing import forged_state
from tests.desim.fleet.conftest import Recorder
from tests.desim.fleet.test_bus import _env, _schema_invalid
from tests.desim.fleet.test_dependable import Rig, _rogue, _wait_until

#: four AGVs of two vendors, on a map whose origin is off the station's and turned by 63 deg
SITE = {
    "map_id": "yard-north",
    "frame": {"origin": [12.5, -3.0], "rotation_deg": 63.0, "snap_tolerance_m": 0.5},
    "discover": {"manufacturers": ["acme"]},
    "agvs": [
        {"manufacturer": "acme", "serial_number": "A-0042", "name": "north-1"},
        {"manufacturer": "acme", "serial_number": "A-0043"},
        {"manufacturer": "robotco", "serial_number": "R7", "dock": 0},
        {"manufacturer": "robotco", "serial_number": "R8"},
    ],
}

SITE_TOML = """
map_id = "yard-north"
[frame]
origin = [12.5, -3.0]
rotation_deg = 63.0
[discover]
manufacturers = ["acme"]
[[agvs]]
manufacturer = "acme"
serial_number = "A-0042"
[[agvs]]
manufacturer = "acme"
serial_number = "A-0043"
[[agvs]]
manufacturer = "robotco"
serial_number = "R7"
dock = 0
[[agvs]]
manufacturer = "robotco"
serial_number = "R8"
"""


def _site():
    return parse_fleet(SITE, "site.toml")


def _scenario(slots=30):
    return with_run_options(load_scenario("gas_station"), horizon_slots=slots)


# ---------------------------------------------------------------------- the map frame
def test_renamed_agvs_in_a_rotated_offset_frame_run_as_gastwins_own():
    """The same plant, seed and allocator: gastwin's agv0..3 in the station frame, and the
    site's four AGVs (two vendors) reporting in a map frame offset and turned by 63 deg. The
    master maps positions both ways, so the runs decide alike: the same tasks completed (to
    one), the twin's tracking error as small, nothing refused."""
    sc = _scenario(60)
    ref = Loopback(sc, "greedy", 1)
    ref.run(sc.horizon.horizon_s)
    sent: list = []
    lb = Loopback(sc, "greedy", 1, fleet=_site(), tap=sent.append)
    lb.run(sc.horizon.horizon_s)
    a, b = ref.master.summary(), lb.master.summary()
    assert b["accounted"] and b["generated"] == a["generated"] and b["completed"] >= 5
    assert abs(b["completed"] - a["completed"]) <= 1, (a["completed"], b["completed"])
    assert b["rejected"] == {} and b["ignored"] == {}, (b["rejected"], b["ignored"])
    assert b["position_err_m_p95"] <= 1.0
    assert sorted(b["agvs"]) == ["A-0042", "A-0043", "R7", "R8"]
    # on the bus: the AGVs' own names and map, positions in their frame, not the station's
    frame = _site().frame
    station = lb.master.station
    orders = [json.loads(o.payload) for o in sent if o.kind == "order"]
    assert orders and {o["manufacturer"] for o in orders} <= {"acme", "robotco"}
    for o in orders:
        assert o["serialNumber"] in o["orderId"]
        for n in o["nodes"][1:]:
            p = n["nodePosition"]
            assert p["mapId"] == "yard-north"
            x, y = frame.to_station(p["x"], p["y"])
            r, c = (int(n["nodeId"][1:].split("-")[0]), int(n["nodeId"].split("-")[1]))
            cx, cy = station.grid.cell_center_xy((r, c))
            assert math.hypot(x - cx, y - cy) < 1e-6  # an AGV-frame point of that cell
    states = [json.loads(o.payload) for o in sent if o.kind == "state"]
    assert {s["agvPosition"]["mapId"] for s in states} == {"yard-north"}
    t0 = topic("acme", "A-0042", "state")
    assert any(o.topic == t0 for o in sent)


# ---------------------------------------------------------------------- the checks, in-process
def _fs(lb, *args, **kw):
    """A forged state stamped with the loopback's clock (its wall time of now)."""
    return forged_state(*args, timestamp=iso_timestamp(lb.clock.wall(lb.t)), **kw)


def _running(lb, limit=1700.0):
    while lb.t < limit:
        lb.step(1.0)
        for a in lb.master.agvs:
            if a.task is not None and a.accepted and a.order is not None:
                return a
    raise AssertionError("no AGV took a task")


def _inspect_id(order):
    return next(a.actionId for n in order.nodes for a in n.actions if a.actionType == "inspect")


def test_forged_finished_states_are_not_completions():
    """The issue's forged FINISHED, each way a rogue could try it without being the AGV: its
    true actionId in a state naming no order, in a state naming its order while the AGV has
    not reached the node, another AGV's actionId on its topic, and an actionId never sent:
    none completes the task; each is refused and counted under its cause."""
    lb = Loopback(_scenario(), "greedy", 2)
    m = lb.master
    agv = _running(lb)
    order, task = agv.order, agv.task
    aid = _inspect_id(order)
    t = topic("gastwin", agv.serial, "state")
    other = next(a for a in m.agvs if a is not agv)
    finished = [{"actionId": aid, "actionType": "inspect", "actionStatus": "FINISHED"}]
    hid = 10**6
    cases = [
        ("action_not_running", agv.serial, {"orderId": ""}),
        ("action_node_not_reached", agv.serial, {"orderId": order.orderId}),
        ("action_not_sent", other.serial, {"orderId": order.orderId}),
    ]
    for why, serial, extra in cases:
        hid += 1
        m.receive(
            topic("gastwin", serial, "state"),
            _fs(lb, serial, agv.x, agv.y, hid, actionStates=finished, **extra),
        )
        assert m.rejected[why] == 1, (why, dict(m.rejected))
    hid += 1
    never = [{"actionId": "agv0-999-inspect-t0", "actionStatus": "FINISHED"}]
    m.receive(t, _fs(lb, agv.serial, agv.x, agv.y, hid, actionStates=never))
    assert m.rejected["action_not_sent"] == 2
    assert task in m.tasks and task not in m.completed
    assert agv.action_status.get(aid) != "FINISHED"  # the twin keeps what it believed
    lb.run(_scenario().horizon.horizon_s)  # the true AGV finishes it
    assert task in m.completed and m.summary()["accounted"]


def test_header_naming_another_vehicle_is_refused_and_logged_once(caplog):
    """agv2's state published on agv1's topic: refused (``header_mismatch``), the twin of
    agv1 not moved; a flood of them is one log line (rate-limited per cause)."""
    caplog.set_level(logging.INFO, logger="desim.fleet")
    lb = Loopback(_scenario(), "greedy", 3)
    lb.run(20)
    m = lb.master
    a1 = m.agvs[1]
    x, y = a1.x, a1.y
    cell = m.station.grid.cell_center_xy(m.station.points[5].cell)
    for i in range(50):
        m.receive(topic("gastwin", "agv1", "state"), _fs(lb, "agv2", *cell, 10**6 + i))
    assert m.rejected["header_mismatch"] == 50 and (a1.x, a1.y) == (x, y)
    lines = [r for r in caplog.records if "header_mismatch" in r.getMessage()]
    assert len(lines) == 1 and lines[0].levelno == logging.WARNING
    assert "header names gastwin/agv2" in lines[0].getMessage()


def test_a_state_on_another_map_and_an_unknown_agv_are_refused():
    lb = Loopback(_scenario(), "greedy", 3)
    lb.run(20)
    m = lb.master
    cell = m.station.grid.cell_center_xy(m.station.points[5].cell)
    x0 = m.agvs[0].x
    m.receive(topic("gastwin", "agv0", "state"), _fs(lb, "agv0", *cell, 10**6, map_id="b"))
    m.receive(topic("gastwin", "agv9", "state"), _fs(lb, "agv9", *cell, 10**6))
    m.receive(topic("acme", "agv0", "state"), _fs(lb, "agv0", *cell, 10**6))
    assert m.rejected["wrong_map"] == 1 and m.rejected["unknown_agv"] == 2
    assert m.agvs[0].x == x0


def test_fleet_positions_snap_within_the_tolerance_in_the_agv_frame():
    """With a fleet file, positions are read in the AGVs' frame and then checked on the
    station: one a tenth of a cell inside a blocked cell next to a free one snaps onto the
    free cell (within the fleet's snap_tolerance_m); one beyond the grid is refused."""
    site = _site()
    lb = Loopback(_scenario(), "greedy", 3, fleet=site)
    lb.run(5)
    m = lb.master
    grid = m.station.grid
    h, w = grid.passable.shape
    r, c = next(
        (r, c)
        for r in range(1, h - 1)
        for c in range(1, w - 1)
        if not grid.passable[r, c] and grid.passable[r, c + 1]
    )
    near = site.frame.to_agv((c + 0.9) * grid.cell_m, (r + 0.5) * grid.cell_m)
    far = site.frame.to_agv(w * grid.cell_m + 30.0, h * grid.cell_m + 30.0)
    t = topic("acme", "A-0042", "state")
    snapped = m.counts["position_snapped"]
    m.receive(t, _fs(lb, "A-0042", *near, 10**6, manufacturer="acme", map_id="yard-north"))
    assert m.counts["position_snapped"] == snapped + 1
    a = m._by_serial["A-0042"]
    assert grid.cell_at_xy(a.x, a.y) == (r, c + 1)
    m.receive(t, _fs(lb, "A-0042", *far, 10**6 + 1, manufacturer="acme", map_id="yard-north"))
    assert m.rejected["position_off_map"] == 1


# ---------------------------------------------------------------------- the command line
def _cli(*args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "desim.fleet", *args],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=timeout,
    )


@pytest.mark.parametrize(
    ("edit", "args", "needle"),
    [
        (None, ["--robots", "3"], "--robots: 3"),
        ("[[agvs]]\nmanufacturer = 'x'\nserial_number = 'z'\ndock = 99\n", [], "agvs.4.dock"),
        ("[[agvs]]\nmanufacturer = 'x'\nserial_number = 'R7'\n", [], "serial_number 'R7'"),
        (None, ["--discover-max", "2"], "--discover-max: needs --discover"),
    ],
)
def test_fleet_file_errors_are_one_line_and_exit_2(tmp_path, edit, args, needle):
    p = tmp_path / "fleet.toml"
    p.write_text(SITE_TOML + (edit or ""), encoding="utf-8")
    r = _cli(
        "master",
        "--broker",
        "mqtt://127.0.0.1:1",
        "--scenario",
        "gas_station",
        "--store",
        "off",
        "--fleet",
        str(p),
        *args,
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr[-600:]


def test_discover_needs_a_fleet_file():
    r = _cli("master", "--broker", "mqtt://127.0.0.1:1", "--scenario", "gas_station", "--discover")
    assert r.returncode == 2 and r.stderr.startswith("error: --discover: needs --fleet")


def test_store_identity_names_the_fleet(tmp_path):
    """A store of gastwin's own fleet is not resumed by a site's fleet (and back)."""
    from desim.fleet.common import agv_serials
    from desim.fleet.store import MasterStore, StoreError, identity_of

    sc = _scenario()
    site = load_fleet(_write(tmp_path, SITE_TOML))
    own = identity_of(sc, 1, "greedy", agv_serials(4))
    theirs = identity_of(
        sc, 1, "greedy", [a.serial_number for a in site.agvs], site=site.identity()
    )
    assert theirs["site"]["agvs"][0] == ["acme", "A-0042"] and "site" not in own
    MasterStore(tmp_path / "m.sqlite", own).close()
    with pytest.raises(StoreError):
        MasterStore(tmp_path / "m.sqlite", theirs)


def _write(tmp_path, text):
    p = tmp_path / "site.toml"
    p.write_text(text, encoding="utf-8")
    return p


# ---------------------------------------------------------------------- over Mosquitto
@pytest.mark.slow
def test_forged_inputs_over_mosquitto_are_refused_and_counted(mosquitto):
    """The issue's forged-input cases, by a rogue client on a real broker while the fleet
    runs: a forged FINISHED for each of the 4 AGVs' first inspection (none counts as done), a
    state of one AGV on another's topic, a forged last will of a live AGV (no fault), a state
    on another map, a state of an AGV not in the fleet. Each is refused and counted under its
    own cause; the run goes on and accounts for every task. Today: 4 inspections counted
    done, the foreign state taken, the AGV faulted, the map ignored."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=16, rate=3.0)
    rig = Rig(sc, 21, mosquitto.url, speed=30)
    core = rig.core
    seen: dict[str, dict] = {}  # each AGV's first task order, as a rogue reads it off the bus
    forged_tasks: list[int] = []
    done_at_forgery: list[int] = []
    marks: dict = {}

    def on_order(_c, _u, msg):
        o = json.loads(msg.payload)
        if any(a["actionType"] == "inspect" for n in o["nodes"] for a in n["actions"]):
            seen.setdefault(o["serialNumber"], o)

    def forge():
        c = _rogue(mosquitto.url)
        c.on_message = on_order
        c.subscribe("uagv/v2/+/+/order", 0)
        assert _wait_until(lambda: len(seen) == 4, 60), f"orders of {sorted(seen)} only"
        hid = 10**6
        orders = [seen[f"agv{i}"] for i in range(4)]

        def fin(o):
            aid = next(a["actionId"] for n in o["nodes"] for a in n["actions"])
            return [{"actionId": aid, "actionType": "inspect", "actionStatus": "FINISHED"}]

        forged_tasks.extend(
            next(
                p["value"]
                for n in o["nodes"]
                for a in n["actions"]
                for p in a["actionParameters"]
                if p["key"] == "taskId"
            )
            for o in orders
        )
        done_at_forgery.extend(t for t in forged_tasks if t in core.completed)
        variants = [
            ("agv0", {"orderId": "", "actionStates": fin(orders[0])}),  # no order
            ("agv1", {"orderId": orders[1]["orderId"], "actionStates": fin(orders[1])}),
            ("agv2", {"orderId": orders[3]["orderId"], "actionStates": fin(orders[3])}),
            ("agv3", {"orderId": orders[0]["orderId"], "actionStates": fin(orders[3])}),
        ]
        # stamped a little ahead, so that no true state stamped meanwhile makes one late
        ahead = iso_timestamp(datetime.now(UTC) + timedelta(seconds=0.5))
        for serial, extra in variants:
            a = core._by_serial[serial]
            hid += 1
            forged = forged_state(serial, a.x, a.y, hid, timestamp=ahead, **extra)
            c.publish(topic("gastwin", serial, "state"), forged, 1).wait_for_publish(5)
        time.sleep(0.5)
        marks["completed_after_forgery"] = [t for t in forged_tasks if t in core.completed]
        # agv2's state on agv1's topic; a state on another map; an AGV not in the fleet
        a2 = core._by_serial["agv2"]
        for _ in range(3):
            hid += 1
            c.publish(
                topic("gastwin", "agv1", "state"), forged_state("agv2", a2.x, a2.y, hid), 1
            ).wait_for_publish(5)
            hid += 1
            c.publish(
                topic("gastwin", "agv3", "state"),
                forged_state("agv3", 1.0, 1.0, hid, map_id="elsewhere"),
                1,
            ).wait_for_publish(5)
            hid += 1
            c.publish(
                topic("gastwin", "agv7", "state"), forged_state("agv7", 1.0, 1.0, hid), 1
            ).wait_for_publish(5)
        # a forged last will of agv2, which goes on reporting
        will = {
            "headerId": 0,
            "timestamp": iso_timestamp(),
            "version": "2.0.0",
            "manufacturer": "gastwin",
            "serialNumber": "agv2",
            "connectionState": "CONNECTIONBROKEN",
        }
        c.publish(topic("gastwin", "agv2", "connection"), json.dumps(will), 1, retain=True)
        time.sleep(2.0)
        c.publish(topic("gastwin", "agv2", "connection"), b"", 1, retain=True).wait_for_publish(5)
        marks["done"] = True
        c.disconnect()
        c.loop_stop()

    def attempt():
        try:
            forge()
        except BaseException as err:  # reported by the test, not lost in the thread
            marks["error"] = repr(err)

    s = rig.run(during=attempt)
    assert marks.get("done"), (marks, s["rejected"], s["counts"])
    assert s["accounted"] and rig.violations == [], s
    rej = s["rejected"]
    early = set(marks["completed_after_forgery"]) - set(done_at_forgery)
    assert early == set(), f"forged FINISHED completed tasks {early}"
    forged_finished = (
        rej.get("action_not_running", 0)
        + rej.get("action_not_sent", 0)
        + rej.get("action_node_not_reached", 0)
    )
    assert forged_finished == 4, rej
    assert rej.get("header_mismatch", 0) == 3, rej
    assert rej.get("wrong_map", 0) == 3, rej
    assert rej.get("unknown_agv", 0) == 3, rej
    assert rej.get("forged_will", 0) == 1, rej
    c = s["counts"]
    assert c.get("fault_connectionbroken", 0) == 0 and c.get("connection_broken", 0) == 1, c
    assert s["agvs"]["agv2"]["fault"] == ""


@pytest.mark.slow
def test_site_fleet_in_a_rotated_frame_over_mosquitto(mosquitto):
    """The site's four AGVs (two vendors, gastwin's emulator standing in for them) in a map
    frame turned by 63 deg and offset, master and emulator on Mosquitto: tasks completed,
    every message schema-valid, nothing refused, the twin tracking them within a metre."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=16, rate=3.0)
    rec = Recorder(mosquitto.url)
    rig = Rig(sc, 1, mosquitto.url, speed=30, fleet=_site())
    s = rig.run()
    rec.close()
    assert s["accounted"] and s["completed"] >= 4 and rig.violations == [], s
    assert s["rejected"] == {} and s["position_err_m_p95"] <= 1.0, s
    msgs = rec.decoded()
    makers = {t.split("/")[2] for t, _ in msgs if t.startswith("uagv/")}
    assert makers == {"acme", "robotco"}
    assert _schema_invalid(msgs) == []


@pytest.mark.slow
def test_cli_master_and_emulator_with_a_fleet_file(mosquitto, tmp_path):
    """``emulate --fleet`` and ``master --fleet`` as two processes on Mosquitto, as the
    README runs them: the site's AGVs do the plant's work."""
    p = _write(tmp_path, SITE_TOML)
    epoch = iso_timestamp(datetime.now(UTC) + timedelta(seconds=8))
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
        "30",
        "--fleet",
        str(p),
    ]
    emu = subprocess.Popen(
        [sys.executable, "-m", "desim.fleet", "emulate", *common],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    master = _cli("master", *common, "--policy", "greedy", "--json", "--store", "off", timeout=300)
    emu.wait(120)
    assert master.returncode == 0, master.stderr[-2000:]
    s = json.loads(master.stdout)
    assert s["accounted"] and s["completed"] >= 3 and s["rejected"] == {}, s
    assert sorted(s["agvs"]) == ["A-0042", "A-0043", "R7", "R8"]


# ---------------------------------------------------------------------- --discover
MASTER_FILE = {
    "map_id": "yard-north",
    "discover": {"manufacturers": ["acme"]},
    "agvs": [
        {"manufacturer": "acme", "serial_number": "A-1"},
        {"manufacturer": "robotco", "serial_number": "R-1"},
    ],
}
#: what is on the bus: the listed two, two more of acme, one of a vendor not allowed, and a
#: third acme beyond the slots
ON_THE_BUS = {
    "map_id": "yard-north",
    "agvs": [
        *MASTER_FILE["agvs"],
        {"manufacturer": "acme", "serial_number": "A-7"},
        {"manufacturer": "acme", "serial_number": "A-8"},
        {"manufacturer": "evil", "serial_number": "E-1"},
        {"manufacturer": "acme", "serial_number": "A-9"},
    ],
}


def _discovering(seed=5, slots=30):
    from desim.fleet.fleetfile import fleet_scenario

    listed = parse_fleet(MASTER_FILE, "master.toml")
    sc = fleet_scenario(listed, _scenario(slots), discover_max=2)
    return Loopback(
        sc,
        "greedy",
        seed,
        fleet=listed,
        emulated=parse_fleet(ON_THE_BUS, "bus.toml"),
        master_kwargs={"discover_max": 2},
    )


def test_discover_admits_allowed_manufacturers_into_free_slots():
    """``--discover``: AGVs that say ONLINE are admitted while slots are free, if their
    manufacturer is allowed; the others are refused and counted; the discovered AGVs work
    like the listed ones; a factsheet is kept on the twin."""
    lb = _discovering()
    m = lb.master
    assert m.counts["discovered"] == 2
    assert [a.key for a in m.agvs] == [
        ("acme", "A-1"),
        ("robotco", "R-1"),
        ("acme", "A-7"),
        ("acme", "A-8"),
    ]
    assert m.rejected["unknown_agv"] == 1 and m.rejected["discover_full"] == 1
    subs = dict(m.subscriptions())
    assert "uagv/v2/+/+/connection" in subs and "uagv/v2/+/+/factsheet" in subs
    factsheet = {
        "headerId": 0,
        "timestamp": "2026-01-01T00:00:00.000Z",
        "version": "2.0.0",
        "manufacturer": "acme",
        "serialNumber": "A-7",
        "typeSpecification": {"seriesName": "A"},
        "physicalParameters": {"speedMax": 1.2},
    }
    m.receive(topic("acme", "A-7", "factsheet"), json.dumps(factsheet).encode())
    assert m._by_serial["A-7"].factsheet == factsheet
    lb.run(_scenario().horizon.horizon_s)
    s = m.summary()
    assert s["accounted"] and s["completed"] >= 5
    assert {"A-7", "A-8"} <= set(s["agvs"]) and "E-1" not in s["agvs"]
    # the states of the AGVs not admitted are refused; no admitted AGV's is
    assert s["rejected"].get("not_admitted", 0) > 0 and s["rejected"].get("header_mismatch", 0) == 0
    assert m._by_serial["A-7"].seen and m._by_serial["A-8"].seen


def test_discovered_agvs_survive_a_restart_of_the_master(tmp_path):
    """The slots given away are in the store: a restarted master knows A-7 and A-8 again."""
    from desim.fleet.master import MasterCore
    from desim.fleet.store import MasterStore, identity_of, restore
    from desim.policy import make_policy

    lb = _discovering()
    lb.run(120)
    m = lb.master
    ident = identity_of(m.scenario, 5, "greedy", ["A-1", "R-1"], site={"x": 1})
    store = MasterStore(tmp_path / "m.sqlite", ident)
    store.commit(m, full=True)
    pol = make_policy("greedy", m.scenario)
    pol.reset(5)
    again = MasterCore(
        m.scenario, pol, 5, lb.clock, fleet=m.fleet, discover_max=2, station=m.station
    )
    restore(again, store.load())
    store.close()
    assert [a.key for a in again.agvs] == [a.key for a in m.agvs]
    assert again._by_key[("acme", "A-8")].index == 3


@pytest.mark.slow
def test_discover_over_mosquitto(mosquitto):
    """``--discover`` on a real broker: the master subscribes to every manufacturer's
    connection topic, admits the two acme AGVs it does not list (their retained ONLINE or the
    live one), refuses the vendor it does not allow and the acme AGV beyond its slots, and
    the admitted AGVs take orders."""
    from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
    from desim.fleet.common import SimClock
    from desim.fleet.emulator import FleetEmulator
    from desim.fleet.fleetfile import fleet_scenario
    from desim.fleet.master import MasterCore
    from desim.policy import make_policy
    from desim.station import build_station

    listed = parse_fleet(MASTER_FILE, "master.toml")
    sc = fleet_scenario(
        listed,
        with_run_options(load_scenario("gas_station"), horizon_slots=12, rate=4.0),
        discover_max=2,
    )
    station = build_station(sc)
    epoch = datetime.now(UTC)
    addr = BrokerAddress.parse(mosquitto.url)
    on_bus = parse_fleet(ON_THE_BUS, "bus.toml")
    emu = EmulatorNode(
        FleetEmulator(sc, 7, SimClock(30, epoch), station=station, fleet=on_bus), addr
    )
    pol = make_policy("greedy", sc)
    pol.reset(7)
    core = MasterCore(
        sc, pol, 7, SimClock(30, epoch), station=station, fleet=listed, discover_max=2
    )
    master = MasterNode(core, addr)
    rec = Recorder(mosquitto.url, topics=("uagv/+/+/+/order",))
    t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 90,), daemon=True)
    t.start()
    try:
        s = master.run(sc.horizon.horizon_s)
    finally:
        emu.stop()
        t.join(15)
        rec.close()
    assert s["accounted"] and s["counts"]["discovered"] == 2, s
    assert sorted(s["agvs"]) == ["A-1", "A-7", "A-8", "R-1"]
    assert s["rejected"].get("unknown_agv", 0) >= 1  # evil/E-1
    assert s["rejected"].get("discover_full", 0) >= 1  # acme/A-9
    served = {tp.split("/")[3] for tp, _ in rec.decoded()}
    assert served & {"A-7", "A-8"}, served
    assert not served & {"E-1", "A-9"}


def test_a_discovered_agv_speaks_the_version_it_announces(tmp_path):
    """``--discover`` admits a 3.0 AGV by its ONLINE on ``uagv/v3/...`` (header version
    3.0.0) and speaks 3.0 to it, also after a restart from the store; an ONLINE whose header
    version is not of its topic's prefix is refused as ``version_mismatch``."""
    from desim.fleet.common import SimClock
    from desim.fleet.fleetfile import fleet_scenario
    from desim.fleet.master import MasterCore
    from desim.fleet.store import MasterStore, identity_of, restore
    from desim.policy import make_policy

    listed = parse_fleet(MASTER_FILE, "master.toml")
    sc = fleet_scenario(listed, _scenario(), discover_max=2)

    def master():
        pol = make_policy("greedy", sc)
        pol.reset(5)
        return MasterCore(sc, pol, 5, SimClock(30), fleet=listed, discover_max=2)

    def online(serial, version, prefix):
        head = {"headerId": 0, "timestamp": iso_timestamp(), "version": version}
        msg = {**head, "manufacturer": "acme", "serialNumber": serial, "connectionState": "ONLINE"}
        return f"{prefix}/acme/{serial}/connection", json.dumps(msg).encode()

    m = master()
    assert ("uagv/v3/+/+/connection", 1) in m.subscriptions()
    m.receive(*online("A-9", "2.0.0", "uagv/v3"))
    assert m.rejected["version_mismatch"] == 1 and m.counts["discovered"] == 0
    m.receive(*online("A-9", "3.0.0", "uagv/v3"))
    assert m.counts["discovered"] == 1
    assert m.vda_version(m._by_serial["A-9"]) == "3.0.0"
    ident = identity_of(sc, 5, "greedy", ["A-1", "R-1"], site={"x": 1})
    store = MasterStore(tmp_path / "m.sqlite", ident)
    store.commit(m, full=True)
    again = master()
    restore(again, store.load())
    store.close()
    assert again.vda_version(again._by_serial["A-9"]) == "3.0.0"
