"""A bus only the right clients can write: ``python -m desim.fleet acl`` and a real Mosquitto
started with its generated password, ACL and config files (issue 28 item 4)."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import stat
import subprocess
import sys
import threading
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from desim.fleet import acl
from desim.fleet.acl import (
    acl_text,
    address_with,
    credentials_file,
    hash_password,
    read_credentials,
    verify_password,
    write_broker_files,
)
from desim.fleet.brokers import free_port, wait_for_port
from desim.fleet.bus import BrokerAddress, MasterNode, make_client
from desim.fleet.common import ALARM_TOPIC, SimClock, topic
from desim.fleet.emulator import FleetEmulator
from desim.fleet.fleetfile import parse_fleet
from desim.fleet.master import MasterCore
from desim.fleet.messages import iso_timestamp
from desim.policy import make_policy
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station

ROOT = Path(__file__).resolve().parents[3]
N_AGVS = 4  # gas_station's fleet: gastwin/agv0..agv3 (the master's naming without --fleet)


def _fleet(**extra):
    agvs = [{"manufacturer": "gastwin", "serial_number": f"agv{i}"} for i in range(N_AGVS)]
    return parse_fleet({"agvs": agvs, "operators": ["scada"], **extra}, "fleet.toml")


def _env(**extra):
    path = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")
    return dict(os.environ, PYTHONPATH=path, **extra)


def _cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "desim.fleet", *args],
        env=_env(),
        capture_output=True,
        text=True,
        cwd=ROOT,
        **kw,
    )


class SecuredBroker:
    """Mosquitto started with the acl command's files: ``mosquitto -c DIR/mosquitto.conf``."""

    def __init__(self, out: Path, port: int):
        self.out, self.port = out, port
        self.proc = subprocess.Popen(
            [shutil.which("mosquitto") or "mosquitto", "-c", str(out / "mosquitto.conf")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd="/",  # the generated paths are absolute: any working directory does
        )
        if not wait_for_port(port, 15.0):
            self.close()
            raise RuntimeError("the secured mosquitto did not start")

    @property
    def url(self) -> str:
        return f"mqtt://127.0.0.1:{self.port}"

    def addr(self, username: str | None = None) -> BrokerAddress:
        base = BrokerAddress.parse(self.url)
        if username is None:
            return base
        return address_with(base, read_credentials(credentials_file(self.out, username)))

    def password(self, username: str) -> str:
        return str(read_credentials(credentials_file(self.out, username))["password"])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(10)


@pytest.fixture
def secured(tmp_path):
    if shutil.which("mosquitto") is None:
        pytest.skip("mosquitto is not on the PATH (apt-get install mosquitto; .ci/run does)")
    port = free_port()
    write_broker_files(_fleet(), tmp_path / "broker", port, monitors=("spy",))
    broker = SecuredBroker(tmp_path / "broker", port)
    yield broker
    broker.close()


class Client:
    """One MQTT client connected (or refused) synchronously; it records what it receives."""

    def __init__(self, addr: BrokerAddress, name: str, subscribe=(), will=None):
        self.received: list[tuple[str, bytes]] = []
        self.result: list = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._subscribed = threading.Event()
        self.c = make_client(addr, f"{name}-{id(self):x}")
        self.c.reconnect_delay_set(30, 60)  # a refused client stays refused for the test
        if will is not None:
            self.c.will_set(will[0], will[1], qos=1, retain=False)
        self.c.on_connect = self._on_connect
        self.c.on_message = self._on_message
        self.c.on_subscribe = lambda *_: self._subscribed.set()
        self.c.on_connect_fail = self._failed
        self.c.on_disconnect = self._failed  # TLS 1.3: a refused certificate shows after
        self._topics = list(subscribe)
        self.c.connect_async(addr.host, addr.port, keepalive=30)
        self.c.loop_start()
        assert self._done.wait(10), f"{name}: no CONNACK"
        if self.connected and self._topics:
            assert self._subscribed.wait(10)

    def _on_connect(self, client, _u, _f, reason_code, _p) -> None:
        self.result.append(reason_code)
        if not reason_code.is_failure and self._topics:
            client.subscribe([(t, 1) for t in self._topics])
        self._done.set()

    def _failed(self, *_) -> None:
        if not self._done.is_set():
            self.result.append(None)
            self._done.set()

    def _on_message(self, _c, _u, msg) -> None:
        with self._lock:
            self.received.append((msg.topic, bytes(msg.payload)))

    @property
    def connected(self) -> bool:
        return bool(self.result) and self.result[0] is not None and not self.result[0].is_failure

    def publish(self, topic_: str, payload: bytes, retain: bool = False) -> None:
        info = self.c.publish(topic_, payload, qos=1, retain=retain)
        info.wait_for_publish(10)  # PUBACK: the broker has routed (or denied) it

    def got(self, payload: bytes) -> bool:
        with self._lock:
            return any(p == payload for _, p in self.received)

    def wait_for(self, payload: bytes, timeout_s: float = 10.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.got(payload):
                return True
            time.sleep(0.02)
        return False

    def drop(self) -> None:
        """Lose the connection without DISCONNECT: the broker sends the will."""
        sock = self.c.socket()
        self.c.loop_stop()
        if sock is not None:
            sock.close()

    def close(self) -> None:
        if self.connected:
            self.c.disconnect()
        self.c.loop_stop()


# ---------------------------------------------------------------------- files and formats
def test_hash_is_mosquitto_passwd_s_own_format(tmp_path):
    """The $7$ entry gastwin writes is the one mosquitto_passwd writes for the same salt."""
    if shutil.which("mosquitto_passwd") is None:
        pytest.skip("mosquitto_passwd is not on the PATH")
    f = tmp_path / "pw"
    subprocess.run(["mosquitto_passwd", "-c", "-b", str(f), "alice", "s3cret"], check=True)
    user, _, stored = f.read_text().strip().partition(":")
    assert user == "alice" and stored.startswith("$7$101$")
    import base64

    salt = base64.b64decode(stored.split("$")[3])
    assert hash_password("s3cret", salt=salt) == stored
    assert verify_password("s3cret", stored) and not verify_password("s3cre", stored)
    assert hash_password("s3cret") != hash_password("s3cret")  # a fresh salt each time


def test_files_are_private_and_the_conf_names_them_absolutely(tmp_path):
    out = tmp_path / "site"
    done = write_broker_files(_fleet(), out, 18830)
    assert done["broker"] == "mqtt://127.0.0.1:18830"
    for f in [out / "passwd", out / "acl", *(out / "clients").rglob("*")]:
        mode = stat.S_IMODE(f.stat().st_mode)
        assert mode & 0o077 == 0, f"{f} is {oct(mode)}"
    conf = (out / "mosquitto.conf").read_text()
    assert "allow_anonymous false" in conf and "listener 18830 127.0.0.1" in conf
    assert f"password_file {out.resolve() / 'passwd'}" in conf
    assert f"acl_file {out.resolve() / 'acl'}" in conf
    users = [line.split(":")[0] for line in (out / "passwd").read_text().splitlines()]
    assert users == [f"gastwin/agv{i}" for i in range(N_AGVS)] + ["gastwin-master", "scada"]
    cred = read_credentials(credentials_file(out, "gastwin/agv2"))
    assert cred["role"] == "agv" and cred["serial_number"] == "agv2"
    stored = dict(line.split(":", 1) for line in (out / "passwd").read_text().splitlines())
    assert verify_password(cred["password"], stored["gastwin/agv2"])
    assert cred["password"] not in (out / "passwd").read_text() + conf + json.dumps(done)
    with pytest.raises(acl.AclError, match="--force"):
        write_broker_files(_fleet(), out, 18830)
    lines = conf.splitlines()  # a listener's option: after its listener line
    assert lines.index("use_username_as_clientid true") > lines.index("listener 18830 127.0.0.1")


def test_monitor_accounts_read_only_and_names_checked(tmp_path):
    text = acl_text(_fleet(), acl.accounts(_fleet(), monitors=("dashboard",)))
    block = text.split("user dashboard\n")[1].split("\n\n")[0].splitlines()
    assert block and all(line.startswith("topic read ") for line in block)
    with pytest.raises(acl.AclError, match="already an account"):
        acl.accounts(_fleet(), monitors=("scada",))
    with pytest.raises(acl.AclError, match="--monitor"):
        acl.accounts(_fleet(), monitors=("a/b",))
    shared = write_broker_files(_fleet(), tmp_path / "s", 1883, shared_accounts=True)
    assert "use_username_as_clientid" not in Path(shared["conf"]).read_text()


def test_acl_names_each_agv_s_own_topics_only():
    text = acl_text(
        _fleet(agvs=[{"manufacturer": "acme", "serial_number": "A1", "version": "2.0.0"}])
    )
    block = text.split("user acme/A1\n")[1].split("\n\n")[0].splitlines()
    assert block == [
        "topic write uagv/v2/acme/A1/state",
        "topic write uagv/v2/acme/A1/connection",
        "topic write uagv/v2/acme/A1/visualization",
        "topic write uagv/v2/acme/A1/factsheet",
        "topic read uagv/v2/acme/A1/order",
        "topic read uagv/v2/acme/A1/instantActions",
    ]
    op = text.split("user scada\n")[1].split("\n\n")[0]
    assert f"topic write {ALARM_TOPIC}" in op and "uagv" not in op


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--port", "0"], "--port"),
        (["--port", "70000"], "--port"),
        (["--port", "1883", "--host", "a b"], "--host"),
    ],
)
def test_acl_command_bad_input_is_one_error_line(tmp_path, args, needle):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text(
        'operators = ["scada"]\n[[agvs]]\nmanufacturer = "acme"\nserial_number = "A1"\n'
    )
    r = _cli("acl", "--fleet", str(fleet), "--out", str(tmp_path / "o"), *args)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and needle in r.stderr, r.stderr


def test_acl_command_refuses_a_colon_name_and_a_missing_fleet(tmp_path):
    fleet = tmp_path / "fleet.toml"
    fleet.write_text('[[agvs]]\nmanufacturer = "acme"\nserial_number = "A:1"\n')
    r = _cli("acl", "--fleet", str(fleet), "--port", "1883", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "agvs.0.serial_number" in r.stderr and "--certs" in r.stderr
    r = _cli("acl", "--fleet", str(tmp_path / "nope.toml"), "--port", "1", "--out", "x")
    assert r.returncode == 2 and "nope.toml" in r.stderr and r.stderr.count("\n") == 1


# ---------------------------------------------------------------------- on a real Mosquitto
def _state_and_will(serial: str, header_id: int) -> tuple[bytes, bytes]:
    """A plausible state (FINISHED nothing, idle) and last will of gastwin/``serial``."""
    sc = load_scenario("gas_station")
    emu = FleetEmulator(sc, 1, SimClock(1.0), station=build_station(sc), alarms=False)
    out = {o.topic: o.payload for o in emu.step(0.0)}
    state = json.loads(out[topic("gastwin", serial, "state")])
    state["headerId"] = header_id
    will = json.loads(emu.connection(emu.agvs[0], "CONNECTIONBROKEN").payload)
    will.update(serialNumber=serial, headerId=header_id)
    return json.dumps(state).encode(), json.dumps(will).encode()


def test_rogue_clients_cannot_forge_a_state_a_will_an_alarm_or_an_order(secured):
    """Each forged message is denied by the broker: a read-only monitor account sees none of
    them (while the same kinds from the right accounts arrive), and the master's counts hold
    only the legitimate ones; an account taking the master's client id does not disconnect it."""
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=600)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    core = MasterCore(sc, pol, 1, SimClock(1.0), station=build_station(sc))
    master = MasterNode(
        core, secured.addr("gastwin-master"), twin_every_s=0, client_id="gastwin-master-gastwin"
    )
    ran: dict = {}
    t = threading.Thread(target=lambda: ran.update(master.run(1e9)), daemon=True)
    t.start()
    assert master.link.up.wait(10)

    def as_master(topic_: str, payload: bytes, retain: bool = False) -> None:
        master.client.publish(topic_, payload, qos=1, retain=retain).wait_for_publish(10)

    spy = Client(secured.addr("spy"), "spy", ["uagv/#", "gastwin/#"])
    agv0 = Client(
        secured.addr("gastwin/agv0"),
        "agv0",
        [topic("gastwin", "agv0", "order"), topic("gastwin", "agv0", "instantActions")],
    )
    forged: list[bytes] = []

    def forge(client: Client, topic_: str, payload: bytes) -> None:
        forged.append(payload)
        client.publish(topic_, payload)

    # refused outright: anonymous, a wrong password, a master account with an AGV's password
    base = BrokerAddress.parse(secured.url)
    for name, addr in [
        ("anonymous", base),
        ("wrong-password", base.as_client("gastwin/agv0", "not-the-password")),
        ("swapped", base.as_client("gastwin-master", secured.password("gastwin/agv1"))),
    ]:
        c = Client(addr, name)
        assert not c.connected and "authori" in str(c.result[0]).lower(), (name, c.result)
        c.close()

    agv1 = Client(secured.addr("gastwin/agv1"), "agv1")
    scada = Client(secured.addr("scada"), "scada")
    state, _ = _state_and_will("agv0", 900)
    # an AGV's account writing another AGV's state, order, instant actions, the alarm, the intake
    forge(agv1, topic("gastwin", "agv0", "state"), state)
    forge(agv1, topic("gastwin", "agv0", "connection"), _state_and_will("agv0", 901)[1])
    forge(agv1, topic("gastwin", "agv0", "order"), b'{"orderId": "forged-by-agv1"}')
    forge(agv1, topic("gastwin", "agv0", "instantActions"), b'{"forged": "by-agv1"}')
    forge(agv1, ALARM_TOPIC, b'{"point": 3, "id": "forged-by-agv1"}')
    forge(agv1, "gastwin/v1/tasks", b'{"id": "forged-intake-by-agv1", "point": 3}')
    # an operator writing an order or a state; the master writing an alarm or a state
    forge(scada, topic("gastwin", "agv0", "order"), b'{"orderId": "forged-by-scada"}')
    forge(scada, topic("gastwin", "agv0", "state"), _state_and_will("agv0", 902)[0])
    for payload, topic_ in [
        (b'{"point": 4, "id": "forged-by-master"}', ALARM_TOPIC),
        (_state_and_will("agv0", 903)[0], topic("gastwin", "agv0", "state")),
    ]:
        forged.append(payload)
        as_master(topic_, payload)
    agv1.close()
    # an AGV's account taking the master's client id (Mosquitto would hand it over)
    thief = make_client(secured.addr("gastwin/agv1"), "gastwin-master-gastwin")
    thief.connect("127.0.0.1", secured.port)
    thief.loop_start()
    time.sleep(0.5)
    thief.disconnect()
    thief.loop_stop()
    # a last will on another AGV's connection topic, fired by losing the connection
    will = _state_and_will("agv0", 904)[1]
    forged.append(will)
    rogue = Client(
        secured.addr("gastwin/agv1"),
        "rogue-will",
        will=(topic("gastwin", "agv0", "connection"), will),
    )
    assert rogue.connected
    rogue.drop()

    # the same kinds of message from the right accounts arrive (so that silence above means
    # "denied", not "not listening")
    own_state = _state_and_will("agv0", 1)[0]
    agv0.publish(topic("gastwin", "agv0", "state"), own_state)
    alarm = b'{"point": 5, "id": "from-scada"}'
    scada.publish(ALARM_TOPIC, alarm)
    order = b'{"orderId": "from-the-master"}'
    as_master(topic("gastwin", "agv0", "order"), order)
    own_will = json.dumps({**json.loads(_state_and_will("agv0", 2)[1]), "serialNumber": "agv2"})
    agv2 = Client(
        secured.addr("gastwin/agv2"),
        "agv2-w",
        will=(topic("gastwin", "agv2", "connection"), own_will.encode()),
    )
    time.sleep(0.5)  # the rogue's dropped connection (and its will, were it allowed) is seen
    agv2.drop()
    assert spy.wait_for(own_state) and spy.wait_for(alarm) and spy.wait_for(own_will.encode())
    assert agv0.wait_for(order)
    # every client may read the status; an AGV reads no one else's order
    status = b'{"status": "retained"}'
    as_master("gastwin/v1/status", status, retain=True)
    reader = Client(secured.addr("gastwin/agv3"), "status-reader", ["gastwin/v1/status", "uagv/#"])
    assert reader.wait_for(status)
    barrier = _state_and_will("agv0", 3)[0]
    agv0.publish(topic("gastwin", "agv0", "state"), barrier)
    assert spy.wait_for(barrier)
    time.sleep(0.3)  # the master's loop takes the barrier in
    master.stop()
    t.join(15)
    for c in (spy, agv0, scada, reader):
        c.close()

    assert [p for p in forged if spy.got(p) or agv0.got(p)] == []
    assert not reader.got(order) and not reader.got(own_state)
    # the master took the legitimate messages only: 2 states, 1 will, 1 alarm; and it kept
    # its one connection
    assert ran["counts"]["received"] == 4, ran["counts"]
    assert ran["counts"]["states"] == 2 and ran["counts"]["alarms"] == 1
    assert ran["generated"] == 1 and ran["rejected"] == {}
    assert ran["counts"]["broker_connects"] == 1


def test_the_fleet_runs_with_its_own_accounts_and_no_password_leaks(secured, tmp_path):
    """Master and emulated fleet as two processes on the secured broker, every AGV with its own
    account (--credentials DIR), the master with --password-file (-vv, --json, a store): tasks
    complete, every task is accounted, and no password shows in any output, log or the store."""
    passwords = [
        read_credentials(f)["password"] for f in sorted((secured.out / "clients").glob("*.json"))
    ]
    pw_file = tmp_path / "master.pw"
    pw_file.write_text(secured.password("gastwin-master") + "\n")
    pw_file.chmod(0o600)
    store = tmp_path / "master.sqlite"
    epoch = iso_timestamp(datetime.now(UTC) + timedelta(seconds=6))
    common = [
        "--epoch", epoch, "--broker", secured.url, "--scenario", "gas_station",
        "--seed", "1", "--speed", "60", "--horizon-slots", "15", "-vv", "--rate", "2",
        *[f"--set=tasks.kinds.{k}.service_s=30" for k in sorted(load_scenario("gas_station").tasks.kinds)],
    ]  # fmt: skip
    emu = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "emulate",
            *common,
            "--credentials",
            str(secured.out),
        ],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    master = _cli(
        "master", *common, "--username", "gastwin-master", "--password-file", str(pw_file),
        "--policy", "greedy", "--json", "--store", str(store), timeout=300,
    )  # fmt: skip
    emu_out, emu_err = emu.communicate(timeout=120)
    assert master.returncode == 0, master.stderr[-2000:]
    assert emu.returncode == 0, emu_err[-2000:]
    s = json.loads(master.stdout)
    assert s["accounted"] and s["completed"] >= 1 and s["counts"]["online"] == N_AGVS, json.dumps(s)
    assert s["rejected"] == {} and s["counts"]["states"] > 100
    assert json.loads(emu_out)["connects"] == N_AGVS
    with sqlite3.connect(store) as db:
        dump = "\n".join(db.iterdump())
    texts = {"master stdout": master.stdout, "master log": master.stderr}
    texts |= {"emulator stdout": emu_out, "emulator log": emu_err, "store": dump}
    for where, text in texts.items():
        for pw in passwords:
            assert pw not in text, f"a password in the {where}"


def test_a_refused_password_is_one_error_line_without_the_password(secured, tmp_path):
    secret = "wrong-but-secret-123"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "desim.fleet",
            "master",
            "--broker",
            secured.url,
            "--username",
            "gastwin-master",
            "--scenario",
            "gas_station",
            "--store",
            "off",
            "--horizon-slots",
            "1",
            "--connect-timeout-s",
            "5",
            "-vv",
        ],  # fmt: skip
        env=_env(GASTWIN_MQTT_PASSWORD=secret),
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert r.returncode == 2 and "refused" in r.stderr, r.stderr
    assert secret not in r.stderr + r.stdout
    bad = _cli("master", "--broker", f"mqtt://u:{secret}@127.0.0.1:x", "--store", "off")
    assert bad.returncode == 2 and "bad port" in bad.stderr and secret not in bad.stderr
    assert secret not in repr(BrokerAddress.parse(secured.url, "u", secret))


def test_password_options_conflict_and_env(monkeypatch, tmp_path):
    from desim.fleet.cli import _address, _parser

    base = ["master", "--broker", "mqtt://127.0.0.1:1", "--username", "m"]
    monkeypatch.setenv("GASTWIN_MQTT_PASSWORD", "from-env")
    assert _address(_parser().parse_args(base)).password == "from-env"
    f = tmp_path / "pw"
    f.write_text("from-file\nignored\n")
    assert (
        _address(_parser().parse_args([*base, "--password-file", str(f)])).password == "from-file"
    )
    assert _address(_parser().parse_args([*base, "--password", "p"])).password == "p"
    with pytest.raises(ValueError, match="give one"):
        _address(_parser().parse_args([*base, "--password", "p", "--password-file", str(f)]))
    with pytest.raises(ValueError, match="--cert and --key"):
        _address(_parser().parse_args([*base, "--cert", "c.pem"]))
    with pytest.raises(ValueError, match="--credentials"):
        _address(_parser().parse_args([*base, "--credentials", str(tmp_path)]))


# ---------------------------------------------------------------------- the site walk-through
@pytest.mark.slow
def test_site_walkthrough_agvs_alarm_and_status_on_the_secured_broker(tmp_path):
    """The README's walk-through with examples/site/: the acl command on its fleet file, the
    secured Mosquitto, the two vda-5050-lib AGVs with their own accounts (their states reach
    the master's account, under their own manufacturer and serial numbers), an alarm by
    mosquitto_pub from the operator's options file, the status read by mosquitto_sub. (The
    master driving them needs ``--fleet``, tested where it is built.)"""
    node = shutil.which("node")
    lib = ROOT / "tests/desim/fleet/interop/node_modules/vda-5050-lib"
    if node is None or not lib.is_dir() or shutil.which("mosquitto_pub") is None:
        pytest.skip(
            "needs node, vda-5050-lib (npm ci --prefix tests/desim/fleet/interop), mosquitto-clients"
        )
    site = ROOT / "examples/site"
    out, port = tmp_path / "site", free_port()
    r = _cli(
        "acl", "--fleet", str(site / "fleet.toml"), "--port", str(port), "--out", str(out),
        "--monitor", "spy",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    broker = SecuredBroker(out, port)
    agvs = None
    try:
        spy = Client(broker.addr("spy"), "spy", ["uagv/#", "gastwin/#"])
        agvs = subprocess.Popen(
            [node, str(site / "agvs.mjs"), str(site / "agvs.json"), str(out), "10"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert agvs.stdout is not None and agvs.stdout.readline().strip() == "ready"
        end = time.monotonic() + 20
        seen: set[str] = set()
        while time.monotonic() < end and len(seen) < 2:
            with spy._lock:
                seen = {
                    json.loads(p)["serialNumber"]
                    for t, p in spy.received
                    if t.startswith("uagv/v2/RobotCompany/") and t.endswith("/state")
                }
            time.sleep(0.1)
        assert seen == {"AGV-0001", "AGV-0002"}
        env = dict(os.environ, XDG_CONFIG_HOME=str(out / "clients/scada.mosquitto"))
        alarm = b'{"id": "scada-0001", "point": 3, "kind": "alarm"}'
        subprocess.run(
            ["mosquitto_pub", "-q", "1", "-t", ALARM_TOPIC, "-m", alarm.decode()],
            env=env,
            check=True,
        )
        assert spy.wait_for(alarm)
        master_pub = Client(broker.addr("gastwin-master"), "master-pub")
        master_pub.publish("gastwin/v1/status", b'{"agvs": 2}', retain=True)
        got = subprocess.run(
            ["mosquitto_sub", "-t", "gastwin/v1/status", "-C", "1", "-W", "10"],
            env=env, capture_output=True, text=True, check=True,
        )  # fmt: skip
        assert json.loads(got.stdout) == {"agvs": 2}
        # an AGV's account cannot raise an alarm through the same tools
        agv_env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "agv-opts"))
        (tmp_path / "agv-opts").mkdir()
        cred = read_credentials(credentials_file(out, "RobotCompany/AGV-0001"))
        (tmp_path / "agv-opts/mosquitto_pub").write_text(
            f"-h 127.0.0.1\n-p {port}\n-u {cred['username']}\n-P {cred['password']}\n"
        )
        forged = b'{"id": "forged-by-an-agv", "point": 4}'
        subprocess.run(
            ["mosquitto_pub", "-q", "1", "-t", ALARM_TOPIC, "-m", forged.decode()],
            env=agv_env,
            check=True,
        )
        subprocess.run(
            ["mosquitto_pub", "-q", "1", "-t", ALARM_TOPIC, "-m", "barrier"], env=env, check=True
        )
        assert spy.wait_for(b"barrier") and not spy.got(forged)
        master_pub.close()
        spy.close()
    finally:
        if agvs is not None:
            agvs.terminate()
            agvs.wait(20)
        broker.close()


@pytest.mark.slow
def test_mutual_tls_with_the_generated_certificates(tmp_path):
    """--certs: the fleet runs on client certificates (common name = user name) and the same
    access rules hold; a client without a certificate is refused."""
    if shutil.which("mosquitto") is None:
        pytest.skip("mosquitto is not on the PATH")
    pytest.importorskip("cryptography")
    from desim.fleet.bus import EmulatorNode

    port = free_port()
    out = tmp_path / "tls"
    done = write_broker_files(_fleet(), out, port, certs=True, monitors=("spy",))
    assert done["auth"] == "certificates" and not (out / "passwd").exists()
    assert (out / "common-names.txt").read_text().split() == [
        *(f"gastwin/agv{i}" for i in range(N_AGVS)),
        "gastwin-master",
        "scada",
        "spy",
    ]
    for key in [out / "ca.key", out / "server.key", *(out / "clients").glob("*.key")]:
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    broker = SecuredBroker(out, port)
    try:
        base = BrokerAddress.parse(f"mqtts://127.0.0.1:{port}", ca_file=str(out / "ca.crt"))
        anonymous = Client(base, "no-cert")
        assert anonymous.result[:1] == [None]  # the TLS handshake fails: no CONNACK
        anonymous.close()

        def addr(username: str) -> BrokerAddress:
            return address_with(base, read_credentials(credentials_file(out, username)))

        spy = Client(addr("spy"), "spy", ["uagv/#"])
        rogue = Client(addr("gastwin/agv1"), "rogue")
        forged = _state_and_will("agv0", 900)[0]
        rogue.publish(topic("gastwin", "agv0", "state"), forged)
        own = _state_and_will("agv1", 1)[0]
        rogue.publish(topic("gastwin", "agv1", "state"), own)
        assert spy.wait_for(own) and not spy.got(forged)
        rogue.close()
        spy.close()

        sc = with_run_options(load_scenario("gas_station"), horizon_slots=5)
        station = build_station(sc)
        pol = make_policy("greedy", sc)
        pol.reset(1)
        epoch = datetime.now(UTC)
        emu = EmulatorNode(
            FleetEmulator(sc, 1, SimClock(60, epoch), station=station),
            base,
            addr_of=lambda m, s: addr(f"{m}/{s}"),
            alarm_addr=addr("scada"),
        )
        core = MasterCore(sc, pol, 1, SimClock(60, epoch), station=station)
        master = MasterNode(core, addr("gastwin-master"))
        t = threading.Thread(target=emu.run, args=(sc.horizon.horizon_s + 180,), daemon=True)
        t.start()
        s = master.run(sc.horizon.horizon_s)
        emu.stop()
        t.join(15)
        assert s["accounted"] and s["counts"]["online"] == N_AGVS and s["counts"]["states"] > 50
        assert s["rejected"] == {}
        # the command line's --cert, --key, --ca-file
        cred = read_credentials(credentials_file(out, "gastwin-master"))
        r = _cli(
            "master", "--broker", f"mqtts://127.0.0.1:{port}", "--cert", cred["cert"],
            "--key", cred["key"], "--ca-file", cred["ca_file"], "--scenario", "gas_station",
            "--horizon-slots", "1", "--speed", "60", "--store", "off", "--json", timeout=120,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["counts"]["broker_connects"] == 1
        r = _cli(
            "master", "--broker", f"mqtts://127.0.0.1:{port}", "--ca-file", cred["ca_file"],
            "--scenario", "gas_station", "--horizon-slots", "1", "--store", "off",
            "--connect-timeout-s", "3", timeout=120,
        )  # fmt: skip
        assert r.returncode == 2 and r.stderr.startswith("error: --broker"), r.stderr
    finally:
        broker.close()
