"""The two viewers: a live plant with its twin (:class:`LiveViewer`) and a trace replay
(:class:`ReplayViewer`), each one viser server with a scene and a panel.

Any number of browsers may watch at once; they share the panel (one plant, one set of
controls). A browser that connects late, or reconnects, gets the whole current scene: viser
keeps the latest state of every node. The plant does not wait for browsers.
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
import time
from collections.abc import Callable

import viser

from desim.policy import available_policies

from .auth import BadFrames, guarded_server
from .frames import Frame, nearest_point, ray_to_ground
from .layout import build_layout
from .live import LiveRunner
from .panel import Panel
from .scene import SceneView
from .timeline import TraceTimeline

__all__ = ["LiveViewer", "PortInUse", "ReplayViewer", "check_port"]


class PortInUse(OSError):
    """The port asked for is taken (viser would silently move to the next one)."""


def check_port(host: str, port: int) -> None:
    """Raise :class:`PortInUse` unless ``host:port`` can be bound now (port 0: any)."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind((host, port))
        except OSError as err:
            raise PortInUse(f"--port: {host}:{port} is in use ({err.strerror})") from None


def _start_server(host: str, port: int, token: str | None = None) -> viser.ViserServer:
    check_port(host, port)
    BadFrames.install()
    with (
        contextlib.redirect_stdout(io.StringIO()),  # viser's banner: we print our own line
        guarded_server(token),
    ):
        server = viser.ViserServer(host=host, port=port, verbose=False)
    if port and server.get_port() != port:  # taken between the check and the bind
        server.stop()
        raise PortInUse(f"--port: {host}:{port} is in use")
    return server


class _Viewer:
    server: viser.ViserServer
    token: str | None = None

    @property
    def url(self) -> str:
        """The address to open (with the token, when one is needed)."""
        query = f"?token={self.token}" if self.token else ""
        return f"http://{self.server.get_host()}:{self.server.get_port()}/{query}"

    @property
    def bad_frames(self) -> int:
        """Browser connections dropped after a malformed websocket message (this process)."""
        return BadFrames.install().count

    @property
    def clients(self) -> int:
        return len(self.server.get_clients())


class LiveViewer(_Viewer):
    """Serve ``runner``'s plant on ``host:port`` (port 0: a free one); with ``token``, only
    to a browser that opened :attr:`url` (see :mod:`web_viewer.auth`)."""

    def __init__(
        self,
        runner: LiveRunner,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
    ):
        self.runner = runner
        self.token = token
        self.server = _start_server(host, port, token)
        plant = runner.plant
        self.layout = build_layout(plant.station)
        t0 = time.monotonic()
        self.scene = SceneView(
            self.server,
            self.layout,
            len(plant.robots),
            plant.scenario.tasks.levels,
            phase=lambda: time.monotonic() - t0,
        )
        sc = plant.scenario
        self.panel = Panel(
            self.server,
            self.scene,
            mode="live",
            title=f"{sc.name}, seed {runner.seed}, {len(plant.robots)} robots (live)",
            speed=runner.speed,
            horizon_s=plant.horizon_s,
            levels=sc.tasks.levels,
            policies=sorted(available_policies()),
            policy=runner.policy_name,
            ghost_threshold_m=runner.ghost_threshold_m,
        )
        self.panel.on_speed = lambda x: runner.set_speed(x)
        self.panel.on_paused = lambda p: runner.set_paused(p)
        self.panel.on_threshold = lambda m: runner.set_ghost_threshold(m)
        self.panel.on_policy = self._switch_policy
        self.panel.on_alarm = self._raise_alarm
        self.panel.pick.on_update(lambda _e: self._picking(bool(self.panel.pick.value)))
        self._click_cb: Callable | None = None
        runner.subscribe(self._draw)

    def _draw(self, frame: Frame) -> None:
        self.scene.apply(frame)
        runner = self.runner
        self.panel.show(frame, runner.history.samples, runner.paused, runner.failed)

    def _switch_policy(self, name: str) -> None:
        if name == self.runner.policy_name:
            return

        def done(fut) -> None:
            err = fut.exception()
            t = self.runner.plant.env.now
            self.panel.note_policy(
                f"error: {err}" if err else f"switched to **{name}** at t = {t:.0f} s"
            )

        self.runner.set_policy(name).add_done_callback(done)

    def _raise_alarm(self, point: int) -> None:
        def done(fut) -> None:
            err = fut.exception()
            t = self.runner.plant.env.now
            text = (
                f"error: {err}" if err else f"alarm task {fut.result()} at p{point}, t = {t:.0f} s"
            )
            self.panel.note_alarm(text)

        self.runner.raise_alarm(point).add_done_callback(done)

    def _picking(self, on: bool) -> None:
        scene = self.server.scene
        if on and self._click_cb is None:

            @scene.on_click()
            def _clicked(event) -> None:
                ground = ray_to_ground(event.ray_origin, event.ray_direction)
                if ground is not None:
                    point = nearest_point(self.layout.points, *ground)
                    if point is not None:
                        self.panel.pick_point(point)

            self._click_cb = _clicked
        elif not on and self._click_cb is not None:
            scene.remove_click_callback(self._click_cb)
            self._click_cb = None

    def start(self) -> None:
        """Draw the first frame and start the plant's thread."""
        self.runner.publish()
        self.runner.start()

    def stop(self) -> None:
        self.runner.stop()
        self.server.stop()


class ReplayViewer(_Viewer):
    """Serve a recorded run on ``host:port``, played at ``speed`` with a time slider."""

    def __init__(
        self,
        timeline: TraceTimeline,
        host: str = "127.0.0.1",
        port: int = 8080,
        speed: float = 60.0,
        frame_hz: float = 20.0,
        title: str = "",
        token: str | None = None,
    ):
        self.timeline = timeline
        self.token = token
        self.server = _start_server(host, port, token)
        self.layout = build_layout(timeline.station)
        start = timeline.start
        t0 = time.monotonic()
        self.scene = SceneView(
            self.server,
            self.layout,
            start.robots,
            start.levels,
            phase=lambda: time.monotonic() - t0,
        )
        self.panel = Panel(
            self.server,
            self.scene,
            mode="replay",
            title=title or f"{start.scenario}, seed {start.seed} (replay)",
            speed=speed,
            horizon_s=timeline.t_end,
            levels=start.levels,
            span=(timeline.t_start, timeline.t_end),
        )
        self.history = timeline.history()
        self.t = timeline.t_start
        self.speed = float(speed)
        self.playing = True
        self.frame_hz = frame_hz
        self.frames_shown = 0
        self.panel.on_speed = self._set_speed
        self.panel.on_paused = self._set_paused
        self.panel.on_seek = self._seek
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _set_speed(self, speed: float) -> None:
        self.speed = speed

    def _set_paused(self, paused: bool) -> None:
        self.playing = not paused

    def _seek(self, t: float) -> None:
        self.t = t

    def show(self, t: float) -> Frame:
        frame = self.timeline.frame_at(t)
        self.scene.apply(frame)
        self.panel.show(frame, [m for m in self.history if m.t <= t])
        self.panel.show_time(t)
        self.frames_shown += 1
        return frame

    def _loop(self) -> None:
        period = 1.0 / self.frame_hz
        last = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            if self.playing:
                self.t = min(self.t + self.speed * (now - last), self.timeline.t_end)
            last = now
            self.show(self.t)
            self._stop.wait(period)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._loop, name="gastwin-replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.server.stop()
