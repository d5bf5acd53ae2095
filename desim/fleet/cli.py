"""``python -m desim.fleet master|emulate|demo``: the fleet bus from the command line.

- ``master --broker URL --scenario NAME --policy NAME [--seed S] [--speed X] [--horizon-slots T] [--json]``
- ``emulate --broker URL --scenario NAME --seed S [--speed X] [--drop P] [--duplicate P]``
- ``demo --scenario NAME --policy NAME [...]``: a private broker on a free loopback port
  (Mosquitto if on the PATH, else amqtt), the emulator and the master in one process; prints
  the master's summary.

Bad input prints one ``error: ...`` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Sequence

from desim.errors import PolicyError, ScenarioError
from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import SimClock
from desim.fleet.emulator import FleetEmulator
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp, parse_timestamp
from desim.options import CommandParser, add_scenario_options, scenario_from_args, status
from desim.policy import make_policy
from desim.station import build_station

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(
        prog="python -m desim.fleet",
        description=__doc__.split("\n\n")[0],
        logging_options=False,  # each subcommand has them
    )
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp: argparse.ArgumentParser, broker: bool) -> None:
        if broker:
            sp.add_argument(
                "--broker", required=True, help="mqtt://[user:pass@]HOST:PORT (mqtts:// for TLS)"
            )
            sp.add_argument("--username", help="broker user name (default: none)")
            sp.add_argument("--password", help="broker password (default: none)")
            sp.add_argument("--tls", action="store_true", help="TLS to the broker")
            sp.add_argument("--ca-file", help="CA certificates for --tls")
        add_scenario_options(sp)
        sp.add_argument(
            "--seed", type=int, default=None, metavar="N", help="run seed (default: the scenario's)"
        )
        sp.add_argument(
            "--speed", type=float, default=1.0, help="simulated seconds per wall second"
        )
        sp.add_argument(
            "--epoch",
            default=None,
            help="wall-clock instant of simulated t = 0 (ISO 8601, UTC); give master and "
            "emulator the same one so that their schedules line up (default: start of the process)",
        )

    def master_opts(sp: argparse.ArgumentParser) -> None:
        sp.add_argument(
            "--policy", default=None, help="allocator (default: the scenario's policy field)"
        )
        sp.add_argument("--json", action="store_true", help="print the summary as JSON")
        sp.add_argument(
            "--stale-s",
            type=float,
            default=60.0,
            help="a robot whose last state is older than this many SIMULATED seconds is "
            "faulted (at --speed X that is STALE_S / X wall seconds: 1 s at 60)",
        )

    def emu_opts(sp: argparse.ArgumentParser) -> None:
        sp.add_argument("--drop", type=float, default=0.0, help="probability a message is lost")
        sp.add_argument(
            "--duplicate", type=float, default=0.0, help="probability a state is sent twice"
        )
        sp.add_argument(
            "--state-period-s", type=float, default=1.0, help="state at least this often (sim s)"
        )

    m = sub.add_parser("master", help="master control on a broker")
    common(m, True)
    master_opts(m)
    e = sub.add_parser("emulate", help="the scenario's robots as VDA 5050 AGVs")
    common(e, True)
    emu_opts(e)
    d = sub.add_parser("demo", help="private broker + emulator + master; prints the summary")
    common(d, False)
    master_opts(d)
    emu_opts(d)
    d.add_argument(
        "--broker-kind",
        default="auto",
        choices=["auto", "mosquitto", "amqtt"],
        help="private broker: Mosquitto if on the PATH, else amqtt (auto), or this one",
    )
    return p


def _check(args: argparse.Namespace) -> None:
    if not args.speed > 0:
        raise ValueError(f"--speed: must be > 0, got {args.speed}")
    for name in ("drop", "duplicate"):
        v = getattr(args, name, 0.0)
        if not 0.0 <= v < 1.0:
            raise ValueError(f"--{name}: must be in [0, 1), got {v}")


def _clock(args) -> SimClock:
    if args.epoch is None:
        return SimClock(args.speed)
    try:
        start = parse_timestamp(args.epoch)
    except ValueError as err:
        raise ValueError(f"--epoch: '{args.epoch}' is not an ISO 8601 instant") from err
    return SimClock(args.speed, start)


def _scenario(args):
    sc = scenario_from_args(args)
    seed = sc.seed if args.seed is None else args.seed
    return sc, seed


def _master(args, sc, seed, station, addr: BrokerAddress) -> MasterNode:
    policy = make_policy(args.policy or sc.policy, sc)
    policy.reset(seed)
    core = MasterCore(sc, policy, seed, _clock(args), station=station, stale_s=args.stale_s)
    return MasterNode(core, addr)


def _emulator(args, sc, seed, station, addr: BrokerAddress) -> EmulatorNode:
    emu = FleetEmulator(
        sc,
        seed,
        _clock(args),
        station=station,
        drop=args.drop,
        duplicate=args.duplicate,
        state_period_s=args.state_period_s,
    )
    return EmulatorNode(emu, addr)


def _print(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, sort_keys=True))
        return
    from desim.report import NA, print_table

    labels = {
        "generated": "tasks generated",
        "completed": "tasks completed",
        "dropped": "tasks dropped",
        "open": "tasks open at the end",
        "accounted": "tasks accounted for",
        "completion_pct": "completion rate (%)",
        "position_err_m_p95": "twin position error, p95 (m)",
        "dispatch_latency_ms_p50": "dispatch latency, median (ms)",
        "dispatch_latency_ms_p95": "dispatch latency, p95 (ms)",
    }
    rows = []
    for k, label in labels.items():
        v = summary[k]
        undefined = k == "completion_pct" and not summary.get("generated")
        rows.append((label, NA if undefined else (f"{v:.2f}" if isinstance(v, float) else str(v))))
    for group in ("counts", "rejected", "ignored"):
        rows.append(
            (f"messages {group}", ", ".join(f"{k}={v}" for k, v in summary[group].items()) or "-")
        )
    print_table(rows, "fleet bus run (VDA 5050)")


def format_hms(t: float) -> str:
    s = int(max(t, 0.0))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def _tick(done: threading.Event, horizon_s: float, speed: float, every_s: float = 15.0) -> None:
    """Where the demo is, every ``every_s`` wall seconds, until ``done`` (it runs in scaled
    real time, so wall time tells simulated time)."""
    t0 = time.monotonic()
    while not done.wait(every_s):
        sim = min((time.monotonic() - t0) * speed, horizon_s)
        status(f"demo: about {format_hms(sim)} of {format_hms(horizon_s)} simulated")


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        _check(args)
        sc, seed = _scenario(args)
        station = build_station(sc)
        if args.command == "demo":
            from desim.fleet.brokers import Broker

            with Broker(args.broker_kind) as broker:
                addr = BrokerAddress.parse(broker.url)
                if args.epoch is None:  # one clock for both sides
                    args.epoch = iso_timestamp()
                emu = _emulator(args, sc, seed, station, addr)
                master = _master(args, sc, seed, station, addr)
                horizon = sc.horizon.horizon_s
                status(
                    f"demo: {broker.kind} broker at {broker.url}, {sc.robots.count} AGVs; "
                    f"{format_hms(horizon)} simulated at {args.speed:g}x takes about "
                    f"{horizon / args.speed:.0f} s"
                )
                t = threading.Thread(target=emu.run, args=(horizon + 5 * args.speed,), daemon=True)
                t.start()
                done = threading.Event()
                ticker = threading.Thread(
                    target=_tick, args=(done, horizon, args.speed), daemon=True
                )
                ticker.start()
                try:
                    summary = master.run(horizon)
                finally:
                    done.set()
                emu.stop()
                t.join(10)
                summary["broker"] = broker.kind
            _print(summary, args.json)
            return 0
        addr = BrokerAddress.parse(
            args.broker, args.username, args.password, args.tls, args.ca_file
        )
        if args.command == "master":
            _print(_master(args, sc, seed, station, addr).run(sc.horizon.horizon_s), args.json)
        else:
            counts = _emulator(args, sc, seed, station, addr).run(
                sc.horizon.horizon_s + 5 * args.speed
            )
            print(json.dumps(counts, sort_keys=True))
        return 0
    except (ScenarioError, PolicyError, ValueError, OSError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
