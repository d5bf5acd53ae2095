"""A headless Chromium driven over the DevTools protocol: just what the browser test needs
(open pages, evaluate JavaScript, take screenshots), on the websockets client viser brings."""

from __future__ import annotations

import base64
import io
import itertools
import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
from PIL import Image
from websockets.sync.client import connect

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",  # viser's WebGL scene renders in software
    "--use-angle=swiftshader",
    "--remote-debugging-port=0",
)


def wait_for(predicate, timeout: float, what: str, poll: float = 0.1):
    """``predicate()``'s first truthy value, polled every ``poll`` s for at most ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def find_chromium() -> str | None:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Page:
    """One tab: ``call`` sends a DevTools command and returns its result."""

    def __init__(self, ws_url: str):
        self._ws = connect(ws_url, max_size=None, open_timeout=20)
        self._ids = itertools.count(1)

    def call(self, method: str, timeout: float = 30.0, **params):
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{method}: no answer in {timeout} s")
            reply = json.loads(self._ws.recv(timeout=left))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def navigate(self, url: str) -> None:
        self.call("Page.enable")
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"JavaScript failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 60.0, poll: float = 0.25):
        """Poll ``expression`` until it is truthy; its value."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(poll)
        raise TimeoutError(f"still false after {timeout} s: {expression}")

    def click_at(self, x: float, y: float) -> None:
        """A left click at page pixel ``(x, y)``, as a user's mouse makes it (press, release)."""
        self.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
        for kind in ("mousePressed", "mouseReleased"):
            self.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)

    def open_tab(self, title: str, tries: int = 20) -> bool:
        """Click the panel's tab ``title`` until it is the selected one (viser's tabs answer
        pointer events, not ``element.click()``, and the tables above them may move them
        between finding and clicking); False if it is not selected after ``tries`` clicks."""
        find = (
            "((title) => { const t = [...document.querySelectorAll('[role=tab]')].find("
            "(e) => e.getAttribute('title') === title); if (!t) return null; "
            "t.scrollIntoView({block: 'nearest'}); "
            "const r = t.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2,"
            f" t.getAttribute('aria-selected') === 'true']; }})({json.dumps(title)})"
        )
        for _ in range(tries):
            found = self.evaluate(find)
            if found is not None and found[2]:
                return True
            if found is not None:
                self.click_at(found[0], found[1])
            time.sleep(1.0)  # a busy page may take a while to draw the tab (or the panel)
        return bool((self.evaluate(find) or [0, 0, False])[2])

    def set_viewport(self, width: int, height: int) -> None:
        """Make the page's viewport exactly ``width`` x ``height`` CSS pixels."""
        self.call(
            "Emulation.setDeviceMetricsOverride",
            width=width, height=height, deviceScaleFactor=1, mobile=False,
        )  # fmt: skip

    def screenshot_png(self) -> bytes:
        # a tab behind another one is not painted (headless Chromium waits for a frame that
        # never comes): bring it to the front first
        self.call("Page.bringToFront")
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])

    def screenshot(self) -> np.ndarray:
        """The page as an (H, W, 3) uint8 array."""
        return np.asarray(Image.open(io.BytesIO(self.screenshot_png())).convert("RGB"))

    def close(self) -> None:
        self._ws.close()


class Chromium:
    """A headless Chromium with a fresh profile, stopped by :meth:`close`."""

    def __init__(self, executable: str, width: int = 1400, height: int = 900):
        self.profile = Path(tempfile.mkdtemp(prefix="gastwin-chromium-"))
        self.log = open(self.profile / "chromium.log", "wb")  # noqa: SIM115 - closed in close()
        self.proc = subprocess.Popen(
            [
                executable,
                *FLAGS,
                f"--user-data-dir={self.profile}",
                f"--window-size={width},{height}",
                "about:blank",
            ],
            stdout=self.log,
            stderr=self.log,
            stdin=subprocess.DEVNULL,
        )
        self.port = self._devtools_port()

    def _devtools_port(self, timeout: float = 30.0) -> int:
        marker = self.profile / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"chromium exited with {self.proc.returncode}: {self.log_text()}"
                )
            if marker.is_file():
                lines = marker.read_text().split()
                if lines:
                    return int(lines[0])
            time.sleep(0.1)
        raise TimeoutError("chromium did not open its DevTools port")

    def _json(self, path: str, method: str = "GET"):
        req = urllib.request.Request(f"http://127.0.0.1:{self.port}{path}", method=method)
        with urllib.request.urlopen(req, timeout=10) as resp:
            return json.loads(resp.read())

    def new_page(self, url: str) -> Page:
        """A new tab showing ``url``."""
        target = self._json("/json/new?about:blank", method="PUT")
        page = Page(target["webSocketDebuggerUrl"])
        page.navigate(url)
        return page

    def log_text(self) -> str:
        self.log.flush()
        return (self.profile / "chromium.log").read_text(errors="replace")[-2000:]

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)
        self.log.close()
        shutil.rmtree(self.profile, ignore_errors=True)
