"""Fleet-bus benchmark: how many AGVs one master control follows over Mosquitto on loopback.

Run from the repository root::

    python benchmarks/fleet.py [--quick] [--wall-s 20] [--store on|off] [--acl]

For 4, 20 and 100 emulated AGVs (``gas_station`` with ``--robots N``, greedy, routine tasks
at 20 times the default rate per robot and 20 s long, so that short runs dispatch), each reporting
its state at 1 Hz of simulated time (and on every change), at increasing ``--speed``: a private
Mosquitto on a free 127.0.0.1 port, the emulator (``python -m desim.fleet emulate``) and the
master (``python -m desim.fleet master --json``) as two processes, and in this process a bare
paho subscriber to the same state topics. Per run: the state messages per second the master
processed (twin updated) and those the bare subscriber received over the master's run, their
ratio, the messages left unprocessed in the master's inbox at the end, and the dispatch latency
(a state showing an AGV free with work waiting, to its next order published) p50/p95.

With ``--acl`` the broker is the secured one of ``python -m desim.fleet acl`` (a fleet file of
the run's AGVs, a password per account, the access rules; the same queue settings as the plain
broker), every emulated AGV connects with its own account (``--credentials DIR``), the master
and the bare subscriber with a read-only monitor account.

Every run lasts ``--wall-s`` wall seconds (the horizon is set to ``wall_s * speed`` simulated
seconds, rounded up to whole slots). Final line ``ratio: <master msgs/s / bare subscriber
msgs/s>`` at 100 AGVs and the highest speed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import machine_line  # noqa: E402
from desim.fleet.brokers import Broker  # noqa: E402
from desim.fleet.bus import BrokerAddress, make_client  # noqa: E402


def _short_tasks() -> list[str]:
    """``--set`` options making every task 20 s long, so that short runs finish tasks and AGVs
    report themselves free while others wait (what the dispatch latency needs)."""
    from desim.scenario import load_scenario

    sc = load_scenario("gas_station")
    out = ["--set", "tasks.emergent.service_s=20"]
    for kind in sorted(sc.tasks.kinds):
        out += ["--set", f"tasks.kinds.{kind}.service_s=20"]
    return out


SHORT_TASKS = _short_tasks()


class BareSubscriber:
    """Counts state messages, nothing else (the reference)."""

    def __init__(self, url: str, addr: BrokerAddress | None = None):
        self.arrivals: list[float] = []
        ready = threading.Event()
        addr = addr or BrokerAddress.parse(url)
        self.client = make_client(addr, f"bare-{os.getpid()}")
        self.client.on_connect = lambda c, *_: (c.subscribe("uagv/v2/+/+/state", 0), ready.set())
        self.client.on_message = self._on_message
        self.client.connect_async(addr.host, addr.port)
        self.client.loop_start()
        if not ready.wait(10):
            raise RuntimeError("bare subscriber did not connect")

    def _on_message(self, *_):
        self.arrivals.append(time.monotonic())  # list.append is atomic under the GIL

    def close(self):
        self.client.disconnect()
        self.client.loop_stop()


def _cpu_s(pid: int | None) -> float:
    """CPU seconds (user + system) a process has used so far (Linux /proc), 0 if unknown."""
    if pid is None:
        return 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def secured_broker(robots: int, out: Path) -> Broker:
    """The acl command's broker for ``robots`` AGVs ``gastwin/agv0..``, with the plain broker's
    queue and log settings (so that the two differ by the access control alone)."""
    from desim.fleet.acl import write_broker_files
    from desim.fleet.brokers import free_port
    from desim.fleet.fleetfile import parse_fleet

    agvs = [{"manufacturer": "gastwin", "serial_number": f"agv{i}"} for i in range(robots)]
    fleet = parse_fleet({"agvs": agvs, "operators": ["alarms"]}, "benchmark fleet")
    port = free_port()
    done = write_broker_files(fleet, out, port, monitors=("reference",))
    conf = Path(done["conf"])
    with conf.open("a", encoding="utf-8") as f:
        f.write("persistence false\nlog_dest none\nmax_queued_messages 100000\n")
    return Broker("mosquitto", port=port, config=conf)


def one_run(
    robots: int, speed: float, wall_s: float, store: bool = True, acl: bool = False
) -> dict:
    slots = max(1, math.ceil(wall_s * speed / 60.0))
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    with (
        tempfile.TemporaryDirectory() as tmp,
        secured_broker(robots, Path(tmp) / "broker") if acl else Broker("mosquitto") as broker,
    ):
        where = str(Path(tmp) / "master.sqlite") if store else "off"
        creds: list[str] = ["--credentials", str(Path(tmp) / "broker")] if acl else []
        bare_addr = None
        if acl:
            from desim.fleet.acl import address_with, credentials_of

            bare_addr = address_with(
                BrokerAddress.parse(broker.url), credentials_of(Path(tmp) / "broker", "monitor")
            )
        bare = BareSubscriber(broker.url, bare_addr)
        common = [
            "--broker",
            broker.url,
            "--scenario",
            "gas_station",
            "--robots",
            str(robots),
            "--seed",
            "1",
            "--speed",
            str(speed),
            "--horizon-slots",
            str(slots),
            "--rate",
            str(20 * 0.3 * robots / 4),
            *SHORT_TASKS,
            *creds,
        ]
        emu = subprocess.Popen(
            [sys.executable, "-m", "desim.fleet", "emulate", *common],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            cwd=ROOT,
        )
        time.sleep(1.0)  # the fleet connects first; the master then sees every AGV from its start
        broker_cpu0 = _cpu_s(broker.proc.pid if broker.proc else None)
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
                "--stale-s",
                "1e9",
                "--store",
                where,
            ],
            env=env,
            capture_output=True,
            text=True,
            cwd=ROOT,
        )
        broker_cpu = _cpu_s(broker.proc.pid if broker.proc else None) - broker_cpu0
        emu.terminate()
        emu.wait(30)
        bare.close()
    if master.returncode != 0:
        raise RuntimeError(master.stderr[-2000:])
    s = json.loads(master.stdout)
    if os.environ.get("FLEET_BENCH_DEBUG"):
        print(json.dumps({k: v for k, v in s.items() if k != "agvs"}), file=sys.stderr)
    start, end = s["wall_window"]  # the master's loop, on the shared monotonic clock
    master_rate = s["counts"].get("states", 0) / (end - start)
    bare_rate = sum(1 for t in bare.arrivals if start <= t <= end) / (end - start)
    return {
        "robots": robots,
        "speed": speed,
        "master_msgs_s": master_rate,
        "bare_msgs_s": bare_rate,
        "ratio": master_rate / bare_rate if bare_rate else float("nan"),
        "inbox_left": s["inbox_left"],
        "lat_p50_ms": s["dispatch_latency_ms_p50"],
        "lat_p95_ms": s["dispatch_latency_ms_p95"],
        "orders": s["counts"].get("orders", 0),
        "accounted": s["accounted"],
        # the broker's CPU (user + system) per 1000 states the bare subscriber received, over
        # the master's run and its start-up (each state reaches two subscribers)
        "broker_cpu_ms_per_k": 1e6 * broker_cpu / max(len(bare.arrivals), 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs, fewer speeds")
    ap.add_argument(
        "--wall-s", type=float, default=None, help="wall seconds per run (default 20; 6 quick)"
    )
    ap.add_argument(
        "--store",
        choices=["on", "off"],
        default="on",
        help="the master's SQLite store (a fresh file per run) or memory only",
    )
    ap.add_argument(
        "--acl",
        action="store_true",
        help="the secured broker of 'python -m desim.fleet acl': an account per AGV, the "
        "access rules (the bare subscriber on a read-only monitor account)",
    )
    ap.add_argument(
        "--compare-acl",
        type=int,
        default=0,
        metavar="N",
        help="instead of the table: N pairs of runs at 100 AGVs and the highest speed, the open "
        "and the secured broker alternately (what the access control costs, the machine's "
        "load drifting alike for both)",
    )
    args = ap.parse_args()
    if shutil.which("mosquitto") is None:
        print("error: mosquitto is not on the PATH (apt-get install mosquitto)", file=sys.stderr)
        return 2
    wall_s = args.wall_s or (6.0 if args.quick else 20.0)
    plan = (
        {4: [10, 60], 20: [10, 30], 100: [3, 10]}
        if args.quick
        else {4: [10, 30, 120], 20: [10, 30, 60], 100: [3, 10, 20]}
    )
    import paho.mqtt

    print(machine_line(f"paho-mqtt {paho.mqtt.__version__}"))
    print(f"master store: {args.store}")
    if not args.compare_acl:
        print(f"broker: {'secured (acl command: accounts, access rules)' if args.acl else 'open'}")
    print(
        f"each run {wall_s:.0f} wall s; a state per AGV at 1 Hz of simulated time and on change, "
        "at most one per emulator tick (20 ms wall)"
    )
    if args.compare_acl:
        speed = plan[100][-1]
        ratios: dict[bool, list[float]] = {False: [], True: []}
        rates: dict[bool, list[float]] = {False: [], True: []}
        cpu: dict[bool, list[float]] = {False: [], True: []}
        print(
            f"{'broker':>8} {'AGVs':>5} {'speed':>6} {'master msg/s':>13} {'bare msg/s':>11} "
            f"{'ratio':>6} {'broker CPU ms/1000 states':>26}"
        )
        for _ in range(args.compare_acl):
            for acl in (False, True):
                r = one_run(100, speed, wall_s, store=args.store == "on", acl=acl)
                ratios[acl].append(r["ratio"])
                rates[acl].append(r["master_msgs_s"])
                cpu[acl].append(r["broker_cpu_ms_per_k"])
                print(
                    f"{'secured' if acl else 'open':>8} {100:5d} {speed:6.0f} "
                    f"{r['master_msgs_s']:13.1f} {r['bare_msgs_s']:11.1f} {r['ratio']:6.3f} "
                    f"{r['broker_cpu_ms_per_k']:26.1f}",
                    flush=True,
                )

        def median(v: list[float]) -> float:
            return sorted(v)[len(v) // 2]

        med = {k: median(v) for k, v in ratios.items()}
        print(f"median ratio: open {med[False]:.3f}, secured {med[True]:.3f}")
        print(
            f"median master msg/s: open {median(rates[False]):.1f}, "
            f"secured {median(rates[True]):.1f}; median broker CPU ms/1000 states: "
            f"open {median(cpu[False]):.1f}, secured {median(cpu[True]):.1f}"
        )
        print(f"ratio: {med[True]:.3f}")
        return 0
    print(
        f"{'AGVs':>5} {'speed':>6} {'master msg/s':>13} {'bare msg/s':>11} {'ratio':>6} {'left':>5} "
        f"{'lat p50 ms':>11} {'lat p95 ms':>11} {'orders':>6}"
    )
    last = None
    for robots, speeds in plan.items():
        for speed in speeds:
            r = one_run(robots, speed, wall_s, store=args.store == "on", acl=args.acl)
            fmt = lambda v: f"{v:11.1f}" if v is not None else f"{'-':>11}"  # noqa: E731
            print(
                f"{robots:5d} {speed:6.0f} {r['master_msgs_s']:13.1f} {r['bare_msgs_s']:11.1f} {r['ratio']:6.3f} "
                f"{r['inbox_left']:5d} {fmt(r['lat_p50_ms'])} {fmt(r['lat_p95_ms'])} {r['orders']:6d}",
                flush=True,
            )
            last = r
    print(f"ratio: {last['ratio']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
