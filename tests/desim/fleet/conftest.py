"""Brokers for the fleet-bus tests: Debian's Mosquitto on a free loopback port with its own
config file (``.ci/run`` installs it); tests that need it skip with the reason where it is
missing."""

from __future__ import annotations

import json
import shutil
import threading
import time

import pytest

from desim.fleet.bus import BrokerAddress, make_client


@pytest.fixture
def mosquitto():
    if shutil.which("mosquitto") is None:
        pytest.skip("mosquitto is not on the PATH (apt-get install mosquitto; .ci/run does)")
    from desim.fleet.brokers import Broker

    with Broker("mosquitto") as broker:
        yield broker


class Recorder:
    """A bare subscriber to everything on the bus: (topic, decoded payload) in arrival order."""

    def __init__(self, url: str, topics=("uagv/#", "gastwin/#")):
        self.messages: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self.ready = threading.Event()
        self.client = make_client(BrokerAddress.parse(url), f"recorder-{id(self):x}")
        self.client.on_message = self._on_message
        self.client.on_connect = lambda c, *_: (
            c.subscribe([(t, 1) for t in topics]),
            self.ready.set(),
        )
        self.client.connect_async("127.0.0.1", BrokerAddress.parse(url).port)
        self.client.loop_start()
        assert self.ready.wait(10), "recorder did not connect"
        time.sleep(0.2)

    def _on_message(self, _c, _u, msg) -> None:
        with self._lock:
            self.messages.append((msg.topic, msg.payload))

    def close(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()

    def decoded(self):
        with self._lock:
            return [(t, json.loads(p)) for t, p in self.messages]
