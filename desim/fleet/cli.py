"""``python -m desim.fleet master|emulate|demo|acl``: the fleet bus from the command line.

- ``master --broker URL --scenario NAME --policy NAME [--seed S] [--speed X] [--horizon-slots T] [--json]``
- ``emulate --broker URL --scenario NAME --seed S [--speed X] [--drop P] [--duplicate P]``
- ``demo --scenario NAME --policy NAME [...]``: a private broker on a free loopback port
  (Mosquitto if on the PATH, else amqtt), the emulator and the master in one process; prints
  the master's summary.
- ``acl --fleet FILE --port P --out DIR [--host H] [--certs]``: a secured Mosquitto's files
  for the fleet file's accounts (:mod:`desim.fleet.acl`); ``--credentials DIR`` of master and
  emulate then gives each client its own account.

Bad input prints one ``error: ...`` line and exits with status 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from desim.errors import PolicyError, ScenarioError
from desim.fleet.acl import (
    address_with,
    agv_account,
    credentials_file,
    credentials_of,
    operator_credentials,
    read_credentials,
)
from desim.fleet.bus import BrokerAddress, EmulatorNode, MasterNode
from desim.fleet.common import SimClock, agv_serials
from desim.fleet.emulator import FleetEmulator
from desim.fleet.fleetfile import check_docks, fleet_scenario, load_fleet
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp, parse_timestamp
from desim.fleet.plan import choose_plan, plan_digest, plan_targets, use_plan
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

#: ``--order-updates``' default (benchmarks/order_updates.py: what they save)
ORDER_UPDATES_DEFAULT = "off"


def _broker_options(sp: argparse.ArgumentParser) -> None:
    """The broker's address, account and TLS options (master, emulate)."""
    sp.add_argument(
        "--broker", required=True, help="mqtt://[user:pass@]HOST:PORT (mqtts:// for TLS)"
    )
    sp.add_argument("--username", help="broker user name (default: none)")
    sp.add_argument(
        "--password",
        help="broker password; UNSAFE: a command line shows in ps to every user of "
        "the machine: prefer --password-file, $GASTWIN_MQTT_PASSWORD or --credentials",
    )
    sp.add_argument(
        "--password-file",
        metavar="FILE",
        help="read the broker password from the first line of FILE (keep it 0600); "
        "without --password and --password-file: $GASTWIN_MQTT_PASSWORD if set",
    )
    sp.add_argument(
        "--credentials",
        metavar="PATH",
        help="the credentials the acl command wrote: its --out DIR (master: the "
        "master's account; emulate: each AGV's own account and an operator's for the "
        "alarms) or one client's DIR/clients/NAME.json",
    )
    sp.add_argument("--tls", action="store_true", help="TLS to the broker")
    sp.add_argument("--ca-file", help="CA certificates for --tls")
    sp.add_argument("--cert", help="client certificate (PEM) for mutual TLS (implies --tls)")
    sp.add_argument("--key", help="the client certificate's private key (PEM)")
    sp.add_argument(
        "--connect-timeout-s",
        type=float,
        default=10.0,
        help="wall seconds to wait for the first connection to the broker; then an "
        "error and exit 2 (later breaks are retried and logged)",
    )


def _run_options(sp: argparse.ArgumentParser) -> None:
    """The scenario, VDA 5050 version, seed, speed, fleet file and epoch (every run command)."""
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
    sp.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second")
    sp.add_argument(
        "--fleet",
        default=None,
        metavar="FILE",
        help="the site's fleet file (TOML): its AGVs by their own manufacturer and serial "
        "number, its mapId and map frame (the robot count is the file's AGVs); default: "
        "gastwin's own AGVs gastwin/agv0.. on map 'station'",
    )
    sp.add_argument(
        "--epoch",
        default=None,
        help="wall-clock instant of simulated t = 0 (ISO 8601, UTC); give master and "
        "emulator the same one so that their schedules line up (default: start of the process)",
    )


def _common(sp: argparse.ArgumentParser, broker: bool) -> None:
    """The options every run command takes; ``broker``: with the broker options."""
    if broker:
        _broker_options(sp)
    _run_options(sp)


def _allocation_options(sp: argparse.ArgumentParser) -> None:
    """The master's allocator, discovery, summary and staleness options."""
    sp.add_argument(
        "--policy", default=None, help="allocator (default: the scenario's policy field)"
    )
    sp.add_argument(
        "--discover",
        action="store_true",
        help="also admit AGVs that say ONLINE on uagv/v2/+/+/connection, of a manufacturer "
        "the fleet file's [discover] allows, into --discover-max free slots (needs --fleet)",
    )
    sp.add_argument(
        "--discover-max",
        type=int,
        default=None,
        metavar="N",
        help="robots the plant keeps free for discovered AGVs (default 4 with --discover)",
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


def _session_options(sp: argparse.ArgumentParser) -> None:
    """The master's MQTT session, message size and durable store options."""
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


def _plan_options(sp: argparse.ArgumentParser) -> None:
    """The master's inspection plan, status and heartbeat topics and order updates."""
    sp.add_argument(
        "--plan",
        default=None,
        metavar="FILE",
        help="inspection plan (TOML, [[plan]] tables: point or equipment, interval_h, kind, "
        "service_s, priority, hours): routine tasks in rounds from it instead of the "
        "scenario's Poisson arrivals (default: none, the Poisson emulation)",
    )
    sp.add_argument(
        "--status-every-s",
        type=float,
        default=2.0,
        help="publish the fleet and task status, retained, on gastwin/v1/status every this "
        "many WALL seconds (0: off)",
    )
    sp.add_argument(
        "--heartbeat-s",
        type=float,
        default=1.0,
        help="publish a retained heartbeat on gastwin/v1/heartbeat every this many WALL "
        "seconds (0: off); the master's last will marks it not alive",
    )
    sp.add_argument(
        "--order-updates",
        choices=["on", "off"],
        default=ORDER_UPDATES_DEFAULT,
        help="on: append an AGV's next task to its running order (a VDA 5050 order update, "
        "decided a few simulated seconds before its inspection ends) instead of a new "
        f"order per task (default: {ORDER_UPDATES_DEFAULT}; benchmarks/order_updates.py "
        "measures both)",
    )
    sp.add_argument(
        "--order-update-lookahead-s",
        type=float,
        default=5.0,
        metavar="S",
        help="with --order-updates on: how many SIMULATED seconds before an inspection's "
        "predicted end the AGV's next task is decided (at least the master's round trip: "
        "a state, a decision, an order)",
    )


def _master_options(sp: argparse.ArgumentParser) -> None:
    """The master's options (master, demo)."""
    _allocation_options(sp)
    _session_options(sp)
    _plan_options(sp)


def _emulator_options(sp: argparse.ArgumentParser) -> None:
    """The emulator's message loss, duplication and state period options (emulate, demo)."""
    sp.add_argument("--drop", type=float, default=0.0, help="probability a message is lost")
    sp.add_argument(
        "--duplicate", type=float, default=0.0, help="probability a state is sent twice"
    )
    sp.add_argument(
        "--state-period-s", type=float, default=1.0, help="state at least this often (sim s)"
    )


def _acl_parser(sub: argparse._SubParsersAction) -> None:
    """The acl subcommand: a secured Mosquitto's files for a fleet file."""
    a = sub.add_parser(
        "acl",
        help="a secured Mosquitto for a fleet file: password (or certificate) and ACL files, "
        "mosquitto.conf, each client's credentials",
    )
    a.add_argument("--fleet", required=True, metavar="FILE", help="the fleet file (TOML)")
    a.add_argument("--port", required=True, type=int, help="the broker's port")
    a.add_argument("--out", required=True, metavar="DIR", help="where to write the files")
    a.add_argument("--host", default="127.0.0.1", help="the listener's address")
    a.add_argument(
        "--certs",
        action="store_true",
        help="client certificates (mutual TLS, common name = user name) instead of passwords",
    )
    a.add_argument(
        "--monitor",
        action="append",
        default=[],
        metavar="NAME",
        help="a read-only account (a dashboard): reads the AGVs' topics and gastwin's, writes "
        "nothing (repeatable)",
    )
    a.add_argument(
        "--shared-accounts",
        action="store_true",
        help="let an account hold several connections (no use_username_as_clientid): then any "
        "account can take over another's client id and disconnect it, the master's among them",
    )
    a.add_argument(
        "--force", action="store_true", help="replace the files of an earlier run (new secrets)"
    )
    a.add_argument("--json", action="store_true", help="print what was written as JSON")


def _parser() -> argparse.ArgumentParser:
    """The fleet command's parser: the acl, master, emulate and demo subcommands."""
    p = CommandParser(
        prog="python -m desim.fleet",
        description=__doc__.split("\n\n")[0],
        logging_options=False,  # each subcommand has them
    )
    sub = p.add_subparsers(dest="command", required=True)
    _acl_parser(sub)
    m = sub.add_parser("master", help="master control on a broker")
    _common(m, True)
    _master_options(m)
    e = sub.add_parser("emulate", help="the scenario's robots as VDA 5050 AGVs")
    _common(e, True)
    _emulator_options(e)
    d = sub.add_parser("demo", help="private broker + emulator + master; prints the summary")
    _common(d, False)
    _master_options(d)
    _emulator_options(d)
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
    lookahead = getattr(args, "order_update_lookahead_s", 0.0)
    if not (math.isfinite(lookahead) and lookahead >= 0):
        raise ValueError(f"--order-update-lookahead-s: must be >= 0, got {lookahead}")
    if getattr(args, "max_message_bytes", 1024) < 1024:
        raise ValueError(f"--max-message-bytes: must be >= 1024, got {args.max_message_bytes}")
    if not getattr(args, "connect_timeout_s", 1.0) > 0:
        raise ValueError(f"--connect-timeout-s: must be > 0, got {args.connect_timeout_s}")
    for name in ("status_every_s", "heartbeat_s"):
        v = getattr(args, name, 0.0)
        if not (v == 0 or 0.05 <= v <= 86_400):
            flag = "--" + name.replace("_", "-")
            raise ValueError(f"{flag}: must be 0 (off) or in [0.05, 86400] s, got {v}")
    if getattr(args, "discover", False) and args.fleet is None:
        raise ValueError("--discover: needs --fleet (its [discover] names who may join)")
    if getattr(args, "discover_max", None) is not None:
        if not getattr(args, "discover", False):
            raise ValueError("--discover-max: needs --discover")
        if not 1 <= args.discover_max <= 100:
            raise ValueError(f"--discover-max: must be in 1..100, got {args.discover_max}")
    for name in ("drop", "duplicate"):
        v = getattr(args, name, 0.0)
        if not 0.0 <= v < 1.0:
            raise ValueError(f"--{name}: must be in [0, 1), got {v}")


PASSWORD_ENV = "GASTWIN_MQTT_PASSWORD"


def _password(args: argparse.Namespace) -> str | None:
    """--password, else the first line of --password-file, else $GASTWIN_MQTT_PASSWORD."""
    if args.password is not None and args.password_file is not None:
        raise ValueError("--password and --password-file: give one of them")
    if args.password is not None:
        return str(args.password)
    if args.password_file is not None:
        try:
            text = Path(args.password_file).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            why = getattr(err, "strerror", None) or type(err).__name__
            raise ValueError(
                f"--password-file: {args.password_file}: cannot read ({why})"
            ) from None
        first = text.splitlines()[0] if text.strip() else ""
        if not first:
            raise ValueError(f"--password-file: {args.password_file}: empty")
        return first
    return os.environ.get(PASSWORD_ENV) or None


def _address(args: argparse.Namespace) -> BrokerAddress:
    """The broker and this command's client: its account, password or client certificate."""
    own = [args.username, args.password, args.password_file, args.cert, args.key]
    if args.credentials is not None and any(v is not None for v in own):
        raise ValueError(
            "--credentials: gives the account; not with --username, --password, "
            "--password-file, --cert or --key"
        )
    if (args.cert is None) != (args.key is None):
        raise ValueError("--cert and --key: give both (mutual TLS) or neither")
    addr = BrokerAddress.parse(
        args.broker, args.username, _password(args), args.tls, args.ca_file, args.cert, args.key
    )
    if args.credentials is not None and args.command == "master":
        addr = address_with(addr, credentials_of(args.credentials, "master"))
    return addr


def _agv_addresses(args: argparse.Namespace, addr: BrokerAddress) -> dict:
    """Each emulated AGV's own account (and the alarm system's: an operator's), from the acl
    command's directory ``--credentials DIR``."""
    if args.credentials is None:
        return {}
    where = Path(args.credentials)
    if not where.is_dir():
        raise ValueError(
            f"--credentials {where}: emulate needs the acl command's --out directory "
            "(each AGV has its own account)"
        )

    def addr_of(manufacturer: str, serial: str) -> BrokerAddress:
        path = credentials_file(where, agv_account(manufacturer, serial))
        if not path.is_file():
            raise ValueError(
                f"--credentials {where}: no account for AGV {manufacturer}/{serial} "
                f"({path.name}); is it in the fleet file the acl command read?"
            )
        return address_with(addr, read_credentials(path))

    operator = operator_credentials(where)
    if operator is None:
        log.warning(
            "--credentials %s: no operator account; the station's alarms cannot be published",
            where,
        )
    alarm = address_with(addr, operator) if operator is not None else None
    return {"addr_of": addr_of, "alarm_addr": alarm}


def _acl(args: argparse.Namespace) -> int:
    from desim.fleet.acl import write_broker_files
    from desim.fleet.fleetfile import load_fleet

    fleet = load_fleet(args.fleet)
    done = write_broker_files(
        fleet,
        args.out,
        args.port,
        host=args.host,
        certs=args.certs,
        force=args.force,
        monitors=tuple(args.monitor),
        shared_accounts=args.shared_accounts,
    )
    if args.json:
        print(json.dumps(done, sort_keys=True))
    else:
        roles = Counter(done["accounts"].values())
        print(
            f"wrote {done['conf']} ({done['auth']}: {roles['agv']} AGVs, {roles['master']} "
            f"master, {roles['operator']} operators, {roles['monitor']} monitors; credentials in "
            f"{Path(done['conf']).parent / 'clients'}, each 0600)"
        )
        print(f"run the broker: mosquitto -c {done['conf']}")
    return 0


def _clock(args) -> SimClock:
    if args.epoch is None:
        return SimClock(args.speed)
    try:
        start = parse_timestamp(args.epoch)
    except ValueError as err:
        raise ValueError(f"--epoch: '{args.epoch}' is not an ISO 8601 instant") from err
    return SimClock(args.speed, start)


def _discover_max(args) -> int:
    if not getattr(args, "discover", False):
        return 0
    return 4 if args.discover_max is None else args.discover_max


def _scenario(args):
    """The scenario, its seed and the fleet file (None without ``--fleet``): with one, the
    robot count is the file's AGVs (plus the ``--discover-max`` slots)."""
    sc = scenario_from_args(args)
    seed = sc.seed if args.seed is None else args.seed
    if args.fleet is None:
        return sc, seed, None
    fleet = load_fleet(args.fleet)
    n = fleet.robots(_discover_max(args))
    if args.robots is not None and args.robots != n:
        raise ValueError(f"--robots: {args.robots}, but the fleet file {args.fleet} has {n}")
    return fleet_scenario(fleet, sc, _discover_max(args)), seed, fleet


def _master(args, sc, seed, station, addr: BrokerAddress, fleet=None) -> MasterNode:
    name = args.policy or sc.policy
    policy = make_policy(name, sc, **policy_sets_from_args(args))
    policy.reset(seed)
    # --plan FILE, or the fleet file's [[plan]] (not both)
    plan, plan_source = choose_plan(getattr(args, "plan", None), fleet)
    plan_targets(plan, sc, station, plan_source)  # its errors before the store is opened
    store = None
    where = args.store if args.store is not None else ("off" if args.command == "demo" else "")
    clock = None
    if where != "off":
        path = Path(where) if where else default_store_path(sc, seed)
        plan_id = plan_digest(plan) if plan else None
        if fleet is None:
            identity = identity_of(sc, seed, name, agv_serials(sc.robots.count), plan=plan_id)
        else:
            site = fleet.identity() | {"discover_max": _discover_max(args)}
            serials = [a.serial_number for a in fleet.agvs]
            identity = identity_of(sc, seed, name, serials, site=site, plan=plan_id)
        store = MasterStore(path, identity)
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
        fleet=fleet,
        discover_max=_discover_max(args),
        order_updates=args.order_updates == "on",
        lookahead_s=args.order_update_lookahead_s,
        versions=_versions(args, sc, fleet),
    )
    use_plan(core, plan, plan_source)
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
        status_every_s=args.status_every_s,
        heartbeat_s=args.heartbeat_s,
    )


def _versions(args, sc, fleet=None) -> dict[str, str] | None:
    """``--vda-version`` for every AGV (None: each AGV's own, the fleet file's ``version``
    where it names one, else 2.0.0)."""
    v = getattr(args, "vda_version", DEFAULT_VERSION)
    if v == DEFAULT_VERSION:
        return None
    serials = (
        agv_serials(sc.robots.count) if fleet is None else [a.serial_number for a in fleet.agvs]
    )
    return dict.fromkeys(serials, v)


def _emulator(args, sc, seed, station, addr: BrokerAddress, fleet=None) -> EmulatorNode:
    emu = FleetEmulator(
        sc,
        seed,
        _clock(args),
        station=station,
        fleet=fleet,
        drop=args.drop,
        duplicate=args.duplicate,
        state_period_s=args.state_period_s,
        versions=_versions(args, sc, fleet),
    )
    return EmulatorNode(
        emu,
        addr,
        connect_timeout_s=getattr(args, "connect_timeout_s", 10.0),
        **(_agv_addresses(args, addr) if args.command == "emulate" else {}),
    )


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
    """Seconds ``t`` as ``H:MM:SS`` (negative as 0)."""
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
    """Run the fleet command of ``argv``; its exit status (2: bad input, 130: interrupted)."""
    args = _parser().parse_args(argv)
    try:
        if args.command == "acl":
            return _acl(args)
        _check(args)
        sc, seed, fleet = _scenario(args)
        station = build_station(sc)
        if fleet is not None:
            check_docks(fleet, len(station.docks))
        if args.command == "demo":
            from desim.fleet.brokers import Broker

            with Broker(args.broker_kind) as broker:
                args.broker_kind = broker.kind
                addr = BrokerAddress.parse(broker.url)
                if args.epoch is None:  # one clock for both sides
                    args.epoch = iso_timestamp()
                emu = _emulator(args, sc, seed, station, addr, fleet)
                master = _master(args, sc, seed, station, addr, fleet)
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
        addr = _address(args)
        if args.command == "master":
            node = _master(args, sc, seed, station, addr, fleet)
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
            counts = _emulator(args, sc, seed, station, addr, fleet).run(
                sc.horizon.horizon_s + 5 * args.speed
            )
            print(json.dumps(counts, sort_keys=True))
        return 0
    except (ScenarioError, PolicyError, ValueError, OSError, StoreError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
