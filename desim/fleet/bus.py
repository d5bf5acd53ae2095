"""The MQTT edge (paho-mqtt 2.x): the master control and the emulated fleet on a real broker.

Each side runs its core (:class:`~desim.fleet.master.MasterCore`,
:class:`~desim.fleet.emulator.FleetEmulator`) in one thread: paho's network threads only put
incoming messages on a queue, the loop hands them to the core and publishes what it returns,
and steps it on the simulated clock every ``tick_s`` wall seconds. Clients reconnect by
themselves after a broker restart (and subscribe again in ``on_connect``); each emulated AGV
is its own client with the VDA 5050 last will (``CONNECTIONBROKEN``, retained, QoS 1) and says
``ONLINE`` whenever it (re)connects. Topic QoS follows the standard: 0 for order,
instantActions and state, 1 for connection.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import queue
import socket
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from urllib.parse import urlparse

import paho.mqtt.client as mqtt

from desim.fleet.common import (
    ALARM_TOPIC,
    SUMMARY_TOPIC,
    TWIN_TOPIC,
    Outgoing,
    topic,
)
from desim.fleet.emulator import FleetEmulator
from desim.fleet.master import MasterCore
from desim.fleet.messages import Connection, dump
from desim.fleet.status import STATUS_MAX_BYTES, StatusPublisher
from desim.fleet.store import MasterStore
from desim.fleet.versions import major

__all__ = ["BrokerAddress", "EmulatorNode", "MasterNode", "make_client"]

log = logging.getLogger("desim.fleet")


@dataclass(frozen=True)
class BrokerAddress:
    """Where the broker is: ``mqtt://[user:pass@]host:port`` (``mqtts://`` for TLS), and who
    connects: a user name and password, or (mutual TLS) a client certificate and its key. The
    password never shows in the address's ``repr`` (nor in any message of gastwin's)."""

    host: str
    port: int
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls: bool = False
    ca_file: str | None = None
    cert_file: str | None = None
    key_file: str | None = None

    @classmethod
    def parse(
        cls,
        url: str,
        username: str | None = None,
        password: str | None = None,
        tls: bool = False,
        ca_file: str | None = None,
        cert_file: str | None = None,
        key_file: str | None = None,
    ) -> BrokerAddress:
        """The address of broker URL ``url`` (mqtt or mqtts); ValueError says what is wrong."""
        u = urlparse(url if "://" in url else f"mqtt://{url}")
        shown = _redacted(url)
        if u.scheme not in ("mqtt", "mqtts", "tcp", "ssl"):
            raise ValueError(f"--broker: scheme '{u.scheme}' is not mqtt or mqtts")
        if not u.hostname:
            raise ValueError(f"--broker: no host in '{shown}'")
        secure = tls or u.scheme in ("mqtts", "ssl") or cert_file is not None
        try:
            port = u.port or (8883 if secure else 1883)
        except ValueError:
            raise ValueError(f"--broker: bad port in '{shown}'") from None
        return cls(
            u.hostname,
            port,
            username or u.username,
            password or u.password,
            secure,
            ca_file,
            cert_file,
            key_file,
        )

    def as_client(
        self,
        username: str | None,
        password: str | None = None,
        *,
        cert_file: str | None = None,
        key_file: str | None = None,
        ca_file: str | None = None,
    ) -> BrokerAddress:
        """The same broker, reached as another client (its own account or certificate)."""
        tls = self.tls or cert_file is not None
        return replace(
            self,
            username=username,
            password=password,
            tls=tls,
            cert_file=cert_file,
            key_file=key_file,
            ca_file=ca_file or self.ca_file,
        )


def _redacted(url: str) -> str:
    """``url`` without the password of its ``user:password@`` part."""
    head, sep, tail = url.rpartition("@")
    if not sep:
        return url
    scheme, _, userinfo = head.rpartition("//")
    user = userinfo.split(":", 1)[0]
    return f"{scheme}//{user}:***@{tail}" if scheme else f"{user}:***@{tail}"


def make_client(addr: BrokerAddress, client_id: str, *, persistent: str = "") -> mqtt.Client:
    """A paho 2.x client for ``addr`` (MQTT 3.1.1, clean session, quick reconnects);
    ``persistent``: a session the broker keeps while the client is away (and queues its QoS 1
    messages for): ``"5"`` MQTT 5 with clean start off (the session expiry goes with
    ``connect_async``), ``"3.1.1"`` MQTT 3.1.1 with clean session off."""
    if persistent == "5":
        client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5
        )
    else:
        client = mqtt.Client(
            mqtt.CallbackAPIVersion.VERSION2,
            client_id=client_id,
            protocol=mqtt.MQTTv311,
            clean_session=not persistent,
        )
    if addr.username:
        client.username_pw_set(addr.username, addr.password)
    if addr.tls:  # with a client certificate: mutual TLS
        client.tls_set(
            ca_certs=addr.ca_file,
            certfile=addr.cert_file,
            keyfile=addr.key_file,
            cert_reqs=ssl.CERT_REQUIRED,
        )
    client.reconnect_delay_set(min_delay=1, max_delay=2)
    client.max_queued_messages_set(0)
    return client


class _Link:
    """The first connection of a node's clients, waited for with a timeout: a node that
    cannot reach its broker says why (:class:`ConnectionError`, the command line's
    ``error:`` line) instead of running its horizon unconnected; later breaks are logged and
    retried (paho reconnects by itself)."""

    def __init__(self, addr: BrokerAddress, name: str, expected: int = 1):
        self.addr, self.name, self.expected = addr, name, expected
        self.up = threading.Event()
        self.refused = threading.Event()
        self.closing = False  # our own goodbye: no warning
        self.count = 0
        self.reason = ""
        self._lock = threading.Lock()

    def connected(self, reason_code) -> bool:
        if reason_code.is_failure:
            self.reason = str(reason_code)
            log.warning("%s: the broker refused the connection: %s", self.name, reason_code)
            self.refused.set()  # credentials or identity: waiting would not help
            return False
        with self._lock:
            self.count += 1
            if self.count >= self.expected:
                self.up.set()
        if self.count > self.expected:
            log.info("%s: connected to the broker again", self.name)
        return True

    def on_connect_fail(self, _client, _userdata) -> None:
        self.reason = self.reason or "the connection failed"

    def on_disconnect(self, _client, _userdata, _flags, reason_code, _props) -> None:
        if self.up.is_set() and not self.closing:
            log.warning("%s: lost the broker (%s); reconnecting", self.name, reason_code)

    def wait(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while not self.refused.is_set() and time.monotonic() < end:
            if self.up.wait(min(0.05, max(end - time.monotonic(), 0.0))):
                return
        if self.up.is_set():
            return
        reason = self.reason
        if not reason:
            try:
                with socket.create_connection((self.addr.host, self.addr.port), timeout=2.0):
                    reason = "no MQTT answer (TLS, CA or protocol?)"
            except OSError as err:
                reason = err.strerror or str(err)
        if self.refused.is_set():
            raise ConnectionError(
                f"--broker: {self.addr.host}:{self.addr.port} refused the connection ({reason})"
            )
        raise ConnectionError(
            f"--broker: could not connect to {self.addr.host}:{self.addr.port} within "
            f"{timeout_s:g} s ({reason})"
        )


class _Inbox:
    """Messages from paho's threads to the core's loop."""

    def __init__(self) -> None:
        self.q: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()

    def on_message(self, _client, _userdata, msg) -> None:
        self.q.put((msg.topic, msg.payload, time.monotonic()))


class MasterNode:
    """The master control on a broker. ``run(until_s)`` returns when the simulated clock
    reaches ``until_s`` (or ``stop()`` is called); the core's summary is then final."""

    def __init__(
        self,
        core: MasterCore,
        addr: BrokerAddress,
        *,
        tick_s: float = 0.02,
        on_publish: Callable[[Outgoing], None] | None = None,
        twin_every_s: float = 0.25,
        connect_timeout_s: float = 10.0,
        store: MasterStore | None = None,
        commit_every_s: float = 0.5,
        client_id: str | None = None,
        mqtt_version: str = "5",
        session_expiry_s: int = 3600,
        max_message_bytes: int | None = None,
        status_every_s: float = 2.0,
        heartbeat_s: float = 1.0,
        status_max_bytes: int = STATUS_MAX_BYTES,
    ):
        self.core = core
        # the retained status and heartbeat for the site's systems (desim.fleet.status)
        self.status = StatusPublisher(core, status_every_s, heartbeat_s, status_max_bytes)
        self.store = store
        self.commit_every_s = commit_every_s
        self._last_commit = -math.inf
        if store is not None:
            core.durable = True
        self.tick_s = tick_s
        self.twin_every_s = twin_every_s  # the twin's view for the live view (0: not published)
        self.inbox = _Inbox()
        self.on_publish = on_publish
        self.connects = 0
        self._stop = threading.Event()
        self.connect_timeout_s = connect_timeout_s
        self.link = _Link(addr, "master")
        if max_message_bytes is not None:
            core.max_message_bytes = max_message_bytes
        # a fixed client id: a persistent session, whose QoS 1 messages (alarms, connection
        # states) the broker keeps while the master is away (restart, reconnect)
        persistent = mqtt_version if client_id is not None else ""
        self.client = make_client(
            addr, client_id or f"gastwin-master-{id(self):x}", persistent=persistent
        )
        self.client.on_message = self.inbox.on_message
        self.client.on_connect = self._on_connect
        self.client.on_connect_fail = self.link.on_connect_fail
        self.client.on_disconnect = self.link.on_disconnect
        will = self.status.will()
        if will is not None:
            self.client.will_set(will[0], will[1], qos=1, retain=True)
        if persistent == "5":
            from paho.mqtt.packettypes import PacketTypes
            from paho.mqtt.properties import Properties

            props = Properties(PacketTypes.CONNECT)
            props.SessionExpiryInterval = int(session_expiry_s)
            self.client.connect_async(
                addr.host, addr.port, keepalive=5, clean_start=False, properties=props
            )
        else:
            self.client.connect_async(addr.host, addr.port, keepalive=5)

    def _on_connect(self, client, _userdata, _flags, reason_code, _props) -> None:
        if not self.link.connected(reason_code):
            return
        self.connects += 1
        client.subscribe(self.core.subscriptions())

    def publish(self, o: Outgoing) -> None:
        # an intake answer at QoS 1 (the request came so); the VDA 5050 topics at QoS 0
        """Publish one outgoing message (intake answers at QoS 1, the VDA 5050 topics at QoS 0)."""
        self.client.publish(o.topic, o.payload, qos=1 if o.kind == "intake_reply" else 0)
        if self.on_publish is not None:
            self.on_publish(o)

    def _commit(self, out: list[Outgoing], now_wall: float, force: bool = False) -> bool:
        """Commit the core's state before ``out`` is published (and every ``commit_every_s``
        anyway); False if the store failed (logged, counted: then ``out`` is not published,
        and the resend logic sends the orders again later)."""
        store = self.store
        full = force or now_wall >= self._last_commit + self.commit_every_s
        if store is None or not (out or full):
            return True
        try:
            store.commit(self.core, full=full)
        except Exception:
            self.core.counts["store_errors"] += 1
            log.exception("the store failed to commit; %d messages not published", len(out))
            return False
        if full:
            self._last_commit = now_wall
        return True

    def _send(self, out: list[Outgoing], now_wall: float) -> None:
        if self._commit(out, now_wall):
            for o in out:
                self.publish(o)

    def stop(self) -> None:
        """Ask :meth:`run` to return at its next turn."""
        self._stop.set()

    def run(self, until_s: float) -> dict:
        """Run until simulated time ``until_s`` (or :meth:`stop`); the core's summary."""
        core, clock = self.core, self.core.clock
        self.client.loop_start()
        started = time.monotonic()
        try:
            self.link.wait(self.connect_timeout_s)
            for a in core.agvs:  # resumed from the store: not stale for the master's absence
                if a.readopt:
                    a.t_state = max(a.t_state, clock.now())
            next_tick = next_view = time.monotonic()
            while not self._stop.is_set():
                now_wall = time.monotonic()
                if now_wall >= next_tick:
                    t = clock.now()
                    self._send(core.tick(min(t, until_s), now_wall), now_wall)
                    if self.twin_every_s and now_wall >= next_view:
                        view = json.dumps(core.twin_view()).encode()
                        self.client.publish(TWIN_TOPIC, view, qos=0)
                        next_view = now_wall + self.twin_every_s
                    for topic_, payload in self.status.due(now_wall):
                        self.client.publish(topic_, payload, qos=1, retain=True)
                    if t >= until_s:
                        break
                    next_tick = now_wall + self.tick_s
                try:
                    topic_, payload, wall = self.inbox.q.get(
                        timeout=max(next_tick - time.monotonic(), 0.0)
                    )
                except queue.Empty:
                    continue
                self._send(core.receive(topic_, payload, wall), time.monotonic())
        finally:
            core.counts["broker_connects"] = self.connects
            self._commit([], time.monotonic(), force=True)
            summary = core.summary()
            if self.link.up.is_set():
                infos = [
                    self.client.publish(t, p, qos=1, retain=True) for t, p in self.status.final()
                ]
                infos.append(self.client.publish(SUMMARY_TOPIC, json.dumps(summary), qos=1))
                with contextlib.suppress(RuntimeError, ValueError):
                    for info in infos:
                        info.wait_for_publish(2.0)
            self.link.closing = True
            self.client.disconnect()
            self.client.loop_stop()
        ended = time.monotonic()
        summary["wall_s"] = ended - started
        summary["wall_window"] = [started, ended]  # time.monotonic(): comparable across processes
        summary["inbox_left"] = self.inbox.q.qsize()  # received but not processed by the end
        return summary


class EmulatorNode:
    """The emulated fleet on a broker: one client per AGV (with its last will) and one for
    the station's alarm system. ``addr_of(manufacturer, serial)``: each AGV's own address
    (its account on a broker with access rules, :mod:`desim.fleet.acl`); ``alarm_addr``: the
    alarm system's (an operator account); both default to ``addr``."""

    def __init__(
        self,
        emu: FleetEmulator,
        addr: BrokerAddress,
        *,
        tick_s: float = 0.02,
        connect_timeout_s: float = 10.0,
        addr_of: Callable[[str, str], BrokerAddress] | None = None,
        alarm_addr: BrokerAddress | None = None,
    ):
        self.emu = emu
        self.connect_timeout_s = connect_timeout_s
        self.link = _Link(addr, "emulator", expected=len(emu.agvs))
        self.tick_s = tick_s
        self.inbox = _Inbox()
        self._stop = threading.Event()
        self.connects = 0
        self._lock = threading.Lock()
        self.clients: dict[str, mqtt.Client] = {}
        tag = f"{id(self):x}"
        for agv in emu.agvs:
            own = addr if addr_of is None else addr_of(agv.manufacturer, agv.serial)
            c = make_client(own, f"gastwin-{agv.manufacturer}-{agv.serial}-{tag}")
            will = Connection(**emu.header(agv, "connection"), connectionState="CONNECTIONBROKEN")
            v = agv.version
            c.will_set(
                topic(agv.manufacturer, agv.serial, "connection", v),
                dump(will, v),
                qos=1,
                retain=True,
            )
            c.on_message = self.inbox.on_message
            c.on_connect = self._connected(agv)
            c.on_connect_fail = self.link.on_connect_fail
            c.on_disconnect = self.link.on_disconnect
            c.connect_async(addr.host, addr.port, keepalive=5)
            self.clients[agv.serial] = c
        self.alarm_client = make_client(alarm_addr or addr, f"gastwin-alarms-{tag}")
        self.alarm_client.connect_async(addr.host, addr.port, keepalive=5)

    def _connected(self, agv):
        def on_connect(client, _userdata, _flags, reason_code, _props) -> None:
            if not self.link.connected(reason_code):
                return
            with self._lock:
                self.connects += 1
                online = self.emu.connection(agv, "ONLINE")
                # a fresh will (header) for the next connection, so that each break is news
                will = self.emu.connection(agv, "CONNECTIONBROKEN")
            client.will_set(will.topic, will.payload, qos=1, retain=True)
            base = topic(agv.manufacturer, agv.serial, "", agv.version).rstrip("/")
            subs = (
                ("order", "instantActions", "zoneSet")
                if major(agv.version) >= 3
                else ("order", "instantActions")
            )
            client.subscribe([(f"{base}/{sub}", 0) for sub in subs])
            client.publish(online.topic, online.payload, qos=1, retain=True)

        return on_connect

    def publish(self, o: Outgoing) -> None:
        """Publish one message on its AGV's client (an alarm on the alarm system's)."""
        if o.topic == ALARM_TOPIC:
            self.alarm_client.publish(o.topic, o.payload, qos=1)
            return
        serial = o.topic.split("/")[3]
        self.clients[serial].publish(o.topic, o.payload, qos=0)

    def stop(self) -> None:
        """Ask :meth:`run` to return at its next turn."""
        self._stop.set()

    def disconnect_agv(self, serial: str) -> None:
        """Drop one AGV's connection without DISCONNECT (the broker then sends its will)."""
        c = self.clients[serial]
        sock = c.socket()
        if sock is not None:
            sock.close()

    def restart_agv(self, serial: str) -> None:
        """One AGV reboots where it stands (as after kill -9 and a start): its connection
        breaks without DISCONNECT (the broker sends its will), it forgets its order and counts
        its headers from 0; it reconnects by itself and says ONLINE."""
        with self._lock:
            self.emu._by_serial[serial].restart()
            self.emu._headers.reset(serial)
        self.disconnect_agv(serial)

    def run(self, until_s: float) -> dict:
        """Run until simulated time ``until_s`` (or :meth:`stop`); the emulator's counts."""
        for c in [*self.clients.values(), self.alarm_client]:
            c.loop_start()
        try:
            self.link.wait(self.connect_timeout_s)
            next_tick = time.monotonic()
            while not self._stop.is_set():
                now_wall = time.monotonic()
                if now_wall >= next_tick:
                    t = self.emu.clock.now()
                    with self._lock:
                        out = self.emu.step(min(t, until_s))
                    for o in out:
                        self.publish(o)
                    if t >= until_s:
                        break
                    next_tick = now_wall + self.tick_s
                try:
                    topic_, payload, _ = self.inbox.q.get(
                        timeout=max(next_tick - time.monotonic(), 0.0)
                    )
                except queue.Empty:
                    continue
                with self._lock:
                    self.emu.receive(topic_, payload)
        finally:
            for agv in self.emu.agvs:  # a coordinated goodbye: OFFLINE, then disconnect
                off = self.emu.connection(agv, "OFFLINE")
                self.clients[agv.serial].publish(off.topic, off.payload, qos=1, retain=True)
            self.link.closing = True
            for c in [*self.clients.values(), self.alarm_client]:
                c.disconnect()
                c.loop_stop()
        return dict(self.emu.counts, connects=self.connects)
