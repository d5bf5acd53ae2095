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
import logging
import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from desim.errors import PolicyError, ScenarioError
from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import SimClock, agv_serials
from desim.fleet.emulator import FleetEmulator
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp, parse_timestamp
from desim.fleet.store import MasterStore, StoreError, default_store_path, identity_of, restore
from desim.fleet.versions import DEFAULT_VERSION, VERSIONS
from desim.options import (
    CommandParser,
    add_policy_set_option,
    add_scenario_options,
    policy_sets_from_args,
    scenario_from_args,
    status,
)
from desim.policy import make_policy
from desim.station import build_station

__all__ = ["main"]

log = logging.getLogger("desim.fleet")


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
            sp.add_argument(
                "--connect-timeout-s",
                type=float,
                default=10.0,
                help="wall seconds to wait for the first connection to the broker; then an "
                "error and exit 2 (later breaks are retried and logged)",
            )
        add_scenario_options(sp)
        sp.add_argument(
            "--vda-version",
            choices=VERSIONS,
            default=DEFAULT_VERSION,
            help="the VDA 5050 version every AGV speaks: topics uagv/v2 (2.0.0, 2.1.0) or "
            "uagv/v3 (3.0.0), each message in that version's form (default: %(default)s)",
        )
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
        add_policy_set_option(sp)
        sp.add_argument("--json", action="store_true", help="print the summary as JSON")
        sp.add_argument(
            "--stale-s",
            type=float,
            default=60.0,
            help="a robot whose last state is older than this many SIMULATED seconds is "
            "faulted (at --speed X that is STALE_S / X wall seconds: 1 s at 60)",
        )
        sp.add_argument(
            "--client-id",
            default=None,
            help="the master's MQTT client id, for its persistent session (the broker keeps "
            "its QoS 1 messages, alarms among them, while it is away) "
            "(default: gastwin-master-MANUFACTURER)",
        )
        sp.add_argument(
            "--mqtt-version",
            choices=["5", "3.1.1"],
            default=None,
            help="the master's MQTT version: 5 (clean start off, --session-expiry-s) or 3.1.1 "
            "(clean session off) (default: 5; 3.1.1 for demo's amqtt)",
        )
        sp.add_argument(
            "--session-expiry-s",
            type=int,
            default=3600,
            help="how long the broker keeps the master's session while it is away (MQTT 5)",
        )
        sp.add_argument(
            "--max-message-bytes",
            type=int,
            default=256 * 1024,
            help="a message larger than this is refused before it is parsed (counted oversized)",
        )
        sp.add_argument(
            "--store",
            default=None,
            metavar="PATH|off",
            help="the master's durable state (SQLite): a restart with the same command resumes "
            "from it; 'off': memory only (default: "
            "$XDG_STATE_HOME/gastwin/master-SCENARIO-sSEED.sqlite for master, off for demo)",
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
    if getattr(args, "max_message_bytes", 1024) < 1024:
        raise ValueError(f"--max-message-bytes: must be >= 1024, got {args.max_message_bytes}")
    if not getattr(args, "connect_timeout_s", 1.0) > 0:
        raise ValueError(f"--connect-timeout-s: must be > 0, got {args.connect_timeout_s}")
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
    name = args.policy or sc.policy
    policy = make_policy(name, sc, **policy_sets_from_args(args))
    policy.reset(seed)
    store = None
    where = args.store if args.store is not None else ("off" if args.command == "demo" else "")
    clock = None
    if where != "off":
        path = Path(where) if where else default_store_path(sc, seed)
        store = MasterStore(path, identity_of(sc, seed, name, agv_serials(sc.robots.count)))
        stored = store.clock()
        if stored is not None:
            start = parse_timestamp(stored["epoch"])
            if (
                args.epoch is not None
                and abs((parse_timestamp(args.epoch) - start).total_seconds()) > 1e-3
            ):
                raise StoreError(
                    f"--epoch: {args.epoch} is not the epoch of the run in {path} "
                    f"({stored['epoch']})"
                )
            if stored["speed"] != args.speed:
                raise StoreError(
                    f"--speed: {args.speed:g} is not the speed of the run in {path} "
                    f"({stored['speed']:g})"
                )
            clock = SimClock(args.speed, start)
        else:
            clock = _clock(args)
            store.set_clock(iso_timestamp(clock.start), args.speed)
    core = MasterCore(
        sc,
        policy,
        seed,
        clock or _clock(args),
        station=station,
        stale_s=args.stale_s,
        versions=_versions(args, sc),
    )
    if store is not None and not store.fresh():
        restore(core, store.load())
        log.info("resumed from %s at t = %.1f s", store.path, core.now)
    version = args.mqtt_version or ("3.1.1" if getattr(args, "broker_kind", "") == "amqtt" else "5")
    return MasterNode(
        core,
        addr,
        connect_timeout_s=getattr(args, "connect_timeout_s", 10.0),
        store=store,
        client_id=args.client_id or f"gastwin-master-{core.manufacturer}",
        mqtt_version=version,
        session_expiry_s=args.session_expiry_s,
        max_message_bytes=args.max_message_bytes,
    )


def _versions(args, sc) -> dict[str, str] | None:
    """``--vda-version`` for every AGV (None: 2.0.0, the default, for all)."""
    v = getattr(args, "vda_version", DEFAULT_VERSION)
    return None if v == DEFAULT_VERSION else dict.fromkeys(agv_serials(sc.robots.count), v)


def _emulator(args, sc, seed, station, addr: BrokerAddress) -> EmulatorNode:
    emu = FleetEmulator(
        sc,
        seed,
        _clock(args),
        station=station,
        drop=args.drop,
        duplicate=args.duplicate,
        state_period_s=args.state_period_s,
        versions=_versions(args, sc),
    )
    return EmulatorNode(emu, addr, connect_timeout_s=getattr(args, "connect_timeout_s", 10.0))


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
                args.broker_kind = broker.kind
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
            node = _master(args, sc, seed, station, addr)
            # a service without --horizon-slots: it runs until SIGTERM or SIGINT, then stops
            # dispatching, commits, publishes its summary and exits 0
            until = sc.horizon.horizon_s if args.horizon_slots is not None else math.inf
            for sig in (signal.SIGTERM, signal.SIGINT):
                signal.signal(sig, lambda *_: node.stop())
            try:
                _print(node.run(until), args.json)
            finally:
                if node.store is not None:
                    node.store.close()
        else:
            counts = _emulator(args, sc, seed, station, addr).run(
                sc.horizon.horizon_s + 5 * args.speed
            )
            print(json.dumps(counts, sort_keys=True))
        return 0
    except (ScenarioError, PolicyError, ValueError, OSError, StoreError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
