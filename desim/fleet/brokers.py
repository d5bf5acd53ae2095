"""Private MQTT brokers on loopback: Mosquitto if it is on the PATH, else the pure-Python
``amqtt`` broker. Each runs as a child process on a free 127.0.0.1 port with its own config."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

__all__ = ["Broker", "free_port", "run_amqtt", "start_broker", "wait_for_port"]


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_port(port: int, timeout_s: float = 10.0, host: str = "127.0.0.1") -> bool:
    """Whether ``host``:``port`` accepts a TCP connection within ``timeout_s`` seconds."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return True
        except OSError:
            time.sleep(0.05)
    return False


class Broker:
    """A broker child process; ``url`` is ``mqtt://127.0.0.1:PORT``. ``restart`` stops it and
    starts the same kind on the same port again (tests of a broker restart). ``config``: a
    Mosquitto config file to start it with (its listener must be ``port``), e.g. the secured
    broker of :mod:`desim.fleet.acl`."""

    def __init__(self, kind: str = "auto", port: int | None = None, config: Path | None = None):
        if kind == "auto":
            kind = "mosquitto" if shutil.which("mosquitto") else "amqtt"
        if kind not in ("mosquitto", "amqtt"):
            raise ValueError(f"broker: '{kind}' is not mosquitto, amqtt or auto")
        self.kind = kind
        self.port = port if port is not None else free_port()
        self._dir = tempfile.TemporaryDirectory(prefix="gastwin-broker-")
        if config is not None and kind != "mosquitto":
            raise ValueError("broker: a config file is for mosquitto only")
        self.config = config  # Mosquitto's config file (e.g. the acl command's), else our own
        self.proc: subprocess.Popen | None = None
        self.start()

    @property
    def url(self) -> str:
        """The broker's address, ``mqtt://127.0.0.1:PORT``."""
        return f"mqtt://127.0.0.1:{self.port}"

    def start(self) -> None:
        """Start the broker process and wait for its port (RuntimeError if it does not open)."""
        if self.kind == "mosquitto" and self.config is not None:
            cmd = [shutil.which("mosquitto") or "mosquitto", "-c", str(self.config)]
        elif self.kind == "mosquitto":
            conf = Path(self._dir.name) / "mosquitto.conf"
            conf.write_text(
                f"listener {self.port} 127.0.0.1\nallow_anonymous true\npersistence false\n"
                "log_dest none\nmax_queued_messages 100000\n",
                encoding="utf-8",
            )
            cmd = [shutil.which("mosquitto") or "mosquitto", "-c", str(conf)]
        else:
            cmd = [
                sys.executable,
                "-c",
                f"from desim.fleet.brokers import run_amqtt; run_amqtt({self.port})",
            ]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if not wait_for_port(self.port, 15.0):
            self.stop()
            raise RuntimeError(f"{self.kind} did not start on 127.0.0.1:{self.port}")

    def stop(self) -> None:
        """Terminate the broker process (killed after 5 s); a stopped broker is left as it is."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.proc = None

    def restart(self, down_s: float = 1.0) -> None:
        """Stop the broker, wait ``down_s`` seconds, start it again on the same port."""
        self.stop()
        time.sleep(down_s)
        self.start()

    def close(self) -> None:
        """Stop the broker and remove its temporary directory."""
        self.stop()
        self._dir.cleanup()

    def __enter__(self) -> Broker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_broker(kind: str = "auto") -> Broker:
    """A started broker of ``kind`` (mosquitto, amqtt or auto) on a free port."""
    return Broker(kind)


def run_amqtt(port: int) -> None:  # pragma: no cover - runs in the child process
    """Serve an anonymous amqtt broker on 127.0.0.1:``port`` until killed."""
    import asyncio
    import logging

    from amqtt.broker import Broker as AmqttBroker

    logging.disable(logging.CRITICAL)
    config = {
        "listeners": {"default": {"type": "tcp", "bind": f"127.0.0.1:{port}"}},
        "plugins": {"amqtt.plugins.authentication.AnonymousAuthPlugin": {"allow_anonymous": True}},
    }

    async def main() -> None:
        broker = AmqttBroker(config)
        await broker.start()
        await asyncio.Event().wait()

    asyncio.run(main())
