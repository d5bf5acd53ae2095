"""Chaos benchmark: the master control under a seeded schedule of faults, through a real
Mosquitto on loopback, against the same seed with no faults run beside it.

Run from the repository root::

    python benchmarks/chaos.py [--quick] [--seed 1] [--slots 40] [--speed 20]

One run of the emulated fleet of ``gas_station_heavy`` (in this process, each AGV its own MQTT
client), where Node and ``tests/desim/fleet/interop/node_modules`` are present two
``vda-5050-lib`` virtual AGVs beside it (one more Node process; the fleet grows by two, in
both runs; the output says when they are absent), and the master (``python -m desim.fleet master`` with its SQLite store, a child
process), with, at instants drawn from the seed:

- AGVs killed and restarted where they stood (the connection breaks without DISCONNECT, the
  broker sends the will, the AGV forgets its order and reconnects);
- the broker stopped for 10 s and restarted (3 s with ``--quick``);
- the master killed with SIGKILL and started again with the same command (on its store);
- 10 % of the AGVs' states dropped and 5 % duplicated (the emulator's lossy link; orders and
  instant actions arrive);
- a rogue client publishing malformed, oversized, out-of-order and implausible states.

Then the same seed with no faults (the reference), the same way. It prints: tasks generated,
completed, dropped, open, held by two AGVs at once (two AGVs' states showing the task's
inspection waiting or running at the same time), lost (tasks the master knew and does not
account for, plus alarms the station raised that never became a task), master crashes (an exit
the schedule did not cause), orders sent and rejected, and ``ratio: <completion under chaos /
completion with no faults>``. Targets: 0 lost, 0 double-held, 0 crashes, ratio >= 0.9.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import machine_line  # noqa: E402
from desim.fleet.brokers import Broker  # noqa: E402
from desim.fleet.bus import BrokerAddress, EmulatorNode, make_client  # noqa: E402
from desim.fleet.common import ALARM_TOPIC, SimClock, topic  # noqa: E402
from desim.fleet.emulator import FleetEmulator  # noqa: E402
from desim.fleet.messages import iso_timestamp  # noqa: E402
from desim.scenario import load_scenario, with_run_options  # noqa: E402
from desim.station import build_station  # noqa: E402
from desim.testing import forged_state  # noqa: E402

SCENARIO = "gas_station_heavy"
INTEROP = ROOT / "tests" / "desim" / "fleet" / "interop"
LIB_AGVS = 2  # vda-5050-lib virtual AGVs beside the emulated fleet, where Node is present


def lib_available() -> str | None:
    """Why the vda-5050-lib AGVs cannot run here, or None if they can."""
    if shutil.which("node") is None:
        return "node is not on the PATH"
    if not (INTEROP / "node_modules" / "vda-5050-lib").is_dir():
        return f"vda-5050-lib is not installed (npm ci --prefix {INTEROP.relative_to(ROOT)})"
    return None


def stop_proc(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def start_lib_agvs(url: str, sc, station, serials: list[str], speed: float) -> subprocess.Popen:
    """The last AGVs of the fleet as Siemens' vda-5050-lib virtual AGVs (one Node process,
    tests/desim/fleet/interop/agvs.js), each at its dock, the same speed as the fleet."""
    from desim.fleet.common import MAP_ID, agv_serials

    everyone = agv_serials(sc.robots.count)
    agvs = []
    for serial in serials:
        dock = station.docks[everyone.index(serial) % len(station.docks)]
        x, y = station.grid.cell_center_xy(dock)
        agvs.append({"serial": serial, "x": x, "y": y, "node": f"c{dock[0]}-{dock[1]}"})
    spec = {"manufacturer": "gastwin", "agvs": agvs, "mapId": MAP_ID, "speed": sc.robots.speed_mps}
    proc = subprocess.Popen(
        [
            shutil.which("node") or "node",
            str(INTEROP / "agvs.js"),
            url,
            str(speed),
            json.dumps(spec),
        ],
        cwd=INTEROP,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    line = proc.stdout.readline().strip() if proc.stdout else ""
    if line != "ready":
        proc.kill()
        raise RuntimeError(f"vda-5050-lib AGVs did not start: {proc.stderr.read()[-1500:]}")
    return proc


ENV = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


class Watch:
    """Everything on the bus: which AGVs' states show each task's inspection pending (the
    double-held count), the alarms raised."""

    def __init__(self, url: str):
        self.active: dict[str, set[int]] = {}
        self.double: set[int] = set()
        self.alarm_ids: set[str] = set()
        self.orders: dict[str, int] = {}  # orders sent to each AGV
        self.finished: dict[str, set[int]] = {}  # inspections each AGV reported FINISHED
        self._lock = threading.Lock()
        addr = BrokerAddress.parse(url)
        self.client = make_client(addr, f"chaos-watch-{os.getpid()}")
        self.client.on_connect = lambda c, *_: c.subscribe(
            [
                ("uagv/v2/+/+/state", 0),
                ("uagv/v2/+/+/connection", 1),
                ("uagv/v2/+/+/order", 0),
                (ALARM_TOPIC, 1),
            ]
        )
        self.client.on_message = self._on_message
        self.client.connect_async(addr.host, addr.port)
        self.client.loop_start()

    def _on_message(self, _c, _u, msg) -> None:
        try:
            data = json.loads(msg.payload)
        except ValueError:
            return
        with self._lock:
            if msg.topic == ALARM_TOPIC:
                if isinstance(data, dict) and isinstance(data.get("id"), str):
                    self.alarm_ids.add(data["id"])
                return
            parts = msg.topic.split("/")
            if len(parts) != 5 or not isinstance(data, dict):
                return
            serial, sub = parts[3], parts[4]
            if not serial.startswith("agv") or data.get("serialNumber") != serial:
                return
            if sub == "order":
                self.orders[serial] = self.orders.get(serial, 0) + 1
                return
            if sub == "connection":
                if data.get("connectionState") in ("CONNECTIONBROKEN", "OFFLINE"):
                    self.active[serial] = set()
                return
            if data.get("manufacturer") != "gastwin" or not isinstance(
                data.get("actionStates"), list
            ):
                return
            if data.get("headerId", 0) >= 10**6:  # the rogue's (the AGVs count from 0)
                return
            tasks = set()
            for a in data["actionStates"]:
                hit = re.search(r"-inspect-t(\d+)$", str(a.get("actionId", "")))
                if hit and a.get("actionStatus") in ("WAITING", "INITIALIZING", "RUNNING"):
                    tasks.add(int(hit.group(1)))
                elif hit and a.get("actionStatus") == "FINISHED":
                    self.finished.setdefault(serial, set()).add(int(hit.group(1)))
            self.active[serial] = tasks
            for other, held in self.active.items():
                if other != serial:
                    self.double |= tasks & held

    def finished_by(self, serials: list[str]) -> set[int]:
        with self._lock:
            return set().union(*(self.finished.get(a, set()) for a in serials))

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


def rogue(url: str, stop: threading.Event, rng: np.random.Generator, robots: int) -> dict:
    """Malformed, oversized, out-of-order and implausible states, a few a second."""
    counts = {"malformed": 0, "oversized": 0, "out_of_order": 0, "implausible": 0}
    addr = BrokerAddress.parse(url)
    c = make_client(addr, f"chaos-rogue-{os.getpid()}")
    c.connect_async(addr.host, addr.port)
    c.loop_start()
    big = b'{"a":0,' + b'"a":0,' * 100_000 + b'"b":1}'
    i = 0
    while not stop.wait(0.2):
        i += 1
        serial = f"agv{int(rng.integers(robots))}"
        t = topic("gastwin", serial, "state")
        kind = i % 4
        if kind == 0:
            c.publish(t, bytes(rng.integers(0, 256, size=40, dtype=np.uint8)))
            counts["malformed"] += 1
        elif kind == 1:
            c.publish(t, big)
            counts["oversized"] += 1
        else:
            stamp = datetime.now(UTC) - timedelta(seconds=3600 if kind == 2 else 0)
            msg = forged_state(
                serial, 500.0, 500.0, 10**6 + i, timestamp=iso_timestamp(stamp),
                batteryState={"batteryCharge": 50.0, "charging": False},
            )  # fmt: skip
            c.publish(t, msg)
            counts["out_of_order" if kind == 2 else "implausible"] += 1
    c.disconnect()
    c.loop_stop()
    return counts


def one_run(seed: int, slots: int, speed: float, chaos: bool, quick: bool, lib: int) -> dict:
    from desim.fleet.common import agv_serials

    base = load_scenario(SCENARIO)
    # the lib's AGVs beside the emulated fleet: the fleet grows by them (the same fleet in the
    # reference run, so that the ratio compares like with like)
    robots = base.robots.count + lib
    sc = with_run_options(base, horizon_slots=slots, robots=robots)
    horizon = sc.horizon.horizon_s
    wall_s = horizon / speed
    rng = np.random.default_rng([seed, 25])
    serials = agv_serials(sc.robots.count)
    emulated, lib_serials = serials[: len(serials) - lib], serials[len(serials) - lib :]
    station = build_station(sc)
    with (
        Broker("mosquitto") as broker,
        tempfile.TemporaryDirectory() as tmp,
        contextlib.ExitStack() as stack,
    ):
        lib_proc = start_lib_agvs(broker.url, sc, station, lib_serials, speed) if lib else None
        if lib_proc is not None:
            stack.callback(stop_proc, lib_proc)  # also on an error
        start = datetime.now(UTC) + timedelta(seconds=10)  # the master is up by then
        emu = EmulatorNode(
            FleetEmulator(
                sc,
                seed,
                SimClock(speed, start),
                station=station,
                drop=0.1 if chaos else 0.0,
                duplicate=0.05 if chaos else 0.0,
                drop_in=0.0,
                only=emulated,
            ),
            BrokerAddress.parse(broker.url),
            connect_timeout_s=30.0,
        )
        watch = Watch(broker.url)
        cmd = [
            sys.executable,
            "-m",
            "desim.fleet",
            "master",
            "--broker",
            broker.url,
            "--scenario",
            SCENARIO,
            "--seed",
            str(seed),
            "--speed",
            str(speed),
            "--epoch",
            iso_timestamp(start),
            "--horizon-slots",
            str(slots),
            "--robots",
            str(robots),
            "--policy",
            "greedy",
            "--store",
            str(Path(tmp) / "master.sqlite"),
            "--connect-timeout-s",
            "60",
            "--json",
        ]
        t = threading.Thread(target=emu.run, args=(horizon + 3 * speed,), daemon=True)
        t.start()
        # the schedule, in wall seconds from the epoch
        events: list[tuple[float, str, int]] = []
        if chaos:
            n_agv, n_master = (2, 1) if quick else (4, 2)
            for x in rng.uniform(0.1, 0.8, size=n_agv):
                events.append((float(x) * wall_s, "agv", int(rng.integers(len(emulated)))))
            for x in rng.uniform(0.2, 0.75, size=n_master):
                events.append((float(x) * wall_s, "master", 0))
            events.append((float(rng.uniform(0.3, 0.6)) * wall_s, "broker", 0))
            events.sort()
        stop_rogue = threading.Event()
        rogue_counts: dict = {}
        if chaos:
            rt = threading.Thread(
                target=lambda: rogue_counts.update(
                    rogue(
                        broker.url, stop_rogue, np.random.default_rng([seed, 26]), sc.robots.count
                    )
                ),
                daemon=True,
            )
            rt.start()
        crashes = kills = 0
        proc = subprocess.Popen(
            cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for at, what, who in events:
            delay = (start + timedelta(seconds=at) - datetime.now(UTC)).total_seconds()
            if delay > 0:
                time.sleep(delay)
            if proc.poll() is not None:  # it ended by itself: an unplanned crash
                crashes += 1
                print(
                    f"master crashed (exit {proc.returncode}): {proc.stderr.read()[-1500:]}",
                    file=sys.stderr,
                )
                proc = subprocess.Popen(
                    cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
                )
            if what == "agv":
                emu.restart_agv(f"agv{who}")
            elif what == "master":
                proc.send_signal(signal.SIGKILL)
                proc.wait(10)
                kills += 1
                proc = subprocess.Popen(
                    cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
                )
            else:
                broker.restart(3.0 if quick else 10.0)
        out, err = proc.communicate(timeout=wall_s + 600)
        stop_rogue.set()
        emu.stop()
        t.join(30)
        if lib_proc is not None:
            stop_proc(lib_proc)
        lib_finished = len(watch.finished_by(lib_serials))
        time.sleep(0.5)
        watch.close()
        if proc.returncode != 0:
            crashes += 1
            print(f"master exit {proc.returncode}: {err[-3000:]}", file=sys.stderr)
            s: dict = {
                "generated": 0,
                "completed": 0,
                "dropped": 0,
                "open": 0,
                "counts": {},
                "completion_pct": 0.0,
            }
        else:
            s = json.loads(out)
    c = s["counts"]
    alarms_raised = len(watch.alarm_ids)
    alarms_known = c.get("alarms", 0)
    lost = (s["generated"] - s["completed"] - s["dropped"] - s["open"]) + max(
        alarms_raised - alarms_known, 0
    )
    return {
        "generated": s["generated"],
        "completed": s["completed"],
        "dropped": s["dropped"],
        "open": s["open"],
        "double_held": len(watch.double),
        "lost": lost,
        "crashes": crashes,
        "kills": kills,
        "orders": c.get("orders", 0),
        "rejected": c.get("orders_rejected", 0),
        "completion_pct": s["completion_pct"],
        "restarts": c.get("restarts", 0),
        "faults": c.get("faults", 0),
        "refused": sum(s.get("rejected", {}).values()),
        "rogue": rogue_counts,
        "emulator": dict(emu.emu.counts),
        "lib_agvs": lib_serials,
        "lib_finished": lib_finished,
        "lib_orders": sum(watch.orders.get(a, 0) for a in lib_serials),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a short run, fewer faults")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--slots", type=int, default=None, help="horizon in slots (40; 15 quick)")
    ap.add_argument(
        "--speed", type=float, default=None, help="simulated s per wall s (20; 30 quick)"
    )
    args = ap.parse_args()
    if shutil.which("mosquitto") is None:
        print("error: mosquitto is not on the PATH (apt-get install mosquitto)", file=sys.stderr)
        return 2
    slots = args.slots or (15 if args.quick else 40)
    speed = args.speed or (30.0 if args.quick else 20.0)
    print(machine_line())
    why = lib_available()
    lib = 0 if why else LIB_AGVS
    if why:
        fleet = f"the fleet emulated; no vda-5050-lib AGVs ({why})"
    else:
        fleet = f"the fleet emulated and {lib} vda-5050-lib virtual AGVs beside it"
    print(f"{SCENARIO}, seed {args.seed}, {slots} slots at speed {speed:g}; {fleet}")
    ref = one_run(args.seed, slots, speed, chaos=False, quick=args.quick, lib=lib)
    run = one_run(args.seed, slots, speed, chaos=True, quick=args.quick, lib=lib)
    for name, r in (("no faults", ref), ("chaos", run)):
        print(
            f"{name:>10}: generated {r['generated']}, completed {r['completed']}, dropped "
            f"{r['dropped']}, open {r['open']}, completion {r['completion_pct']:.1f} %"
        )
    print(f"tasks generated            {run['generated']}")
    print(f"tasks completed            {run['completed']}")
    print(f"tasks dropped              {run['dropped']}")
    print(f"tasks open                 {run['open']}")
    print(f"tasks double-held          {run['double_held']}")
    print(f"tasks lost                 {run['lost']}")
    print(
        f"master crashes             {run['crashes']} (planned kills: {run['kills']}, restarts on the store: {run['restarts']})"
    )
    print(f"orders sent                {run['orders']}")
    print(f"orders rejected            {run['rejected']}")
    print(
        f"AGV faults seen            {run['faults']}; messages refused {run['refused']}; rogue {run['rogue']}"
    )
    print(f"emulator                   {run['emulator']}")
    if lib:
        for name, r in (("no faults", ref), ("chaos", run)):
            print(
                f"vda-5050-lib AGVs ({name:>9}) {', '.join(r['lib_agvs'])}: orders "
                f"{r['lib_orders']}, inspections finished {r['lib_finished']}"
            )
    ratio = run["completion_pct"] / ref["completion_pct"] if ref["completion_pct"] else float("nan")
    print(f"ratio: {ratio:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
