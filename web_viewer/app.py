"""The two viewers: a live plant with its twin (:class:`LiveViewer`) and a trace replay
(:class:`ReplayViewer`), each one viser server with a scene and a panel.

Any number of browsers may watch at once; they share the panel (one plant, one set of
controls). A browser that connects late, or reconnects, gets the whole current scene: viser
keeps the latest state of every node. The plant does not wait for browsers.
"""

from __future__ import annotations

import bisect
import contextlib
import io
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

import viser

from desim.policy import available_policies

from .auth import BadFrames, guarded_server
from .console import (
    format_clock,
    replay_log_lines,
    save_trace,
    summary_markdown,
    trace_file_name,
    twin_markdown,
)
from .frames import Frame, nearest_point, ray_to_ground
from .layout import StationLayout, build_layout
from .live import LiveRunner
from .panel import Panel
from .scene import SceneView
from .timeline import TraceTimeline

__all__ = ["DEFAULT_SAVE_DIR", "LiveViewer", "PortInUse", "ReplayViewer", "check_port"]

#: Where "save trace" writes, under the working directory.
DEFAULT_SAVE_DIR = Path("runs") / "live"

T = TypeVar("T")


def _no_wait(call: Callable[[T], object]) -> Callable[[T], None]:
    """``call`` with its result (a future the runner completes later) dropped."""

    def dropped(value: T) -> None:
        call(value)

    return dropped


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
    layout: StationLayout
    scene: SceneView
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

    def _name_points_on_click(self, skip: Callable[[], bool] = lambda: False) -> None:
        """A click on the map names the inspection point nearest to it (viser reports clicks,
        not hovering); ``skip()`` true: leave that click to another callback."""

        @self.server.scene.on_click()
        def _named(event) -> None:
            if skip():
                return
            ground = ray_to_ground(event.ray_origin, event.ray_direction)
            point = None if ground is None else nearest_point(self.layout.points, *ground)
            self.scene.name_point(point)

        self._name_cb = _named


class LiveViewer(_Viewer):
    """Serve ``runner``'s plant on ``host:port`` (port 0: a free one); with ``token``, only
    to a browser that opened :attr:`url` (see :mod:`web_viewer.auth`). "Save trace" writes
    into ``save_dir`` (default ``runs/live`` under the working directory)."""

    def __init__(
        self,
        runner: LiveRunner,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        *,
        save_dir: str | os.PathLike[str] = DEFAULT_SAVE_DIR,
    ):
        self.runner = runner
        self.token = token
        self.save_dir = Path(save_dir)
        self.server = _start_server(host, port, token)
        plant = runner.view
        self.layout = build_layout(plant.station)
        t0 = time.monotonic()
        self.scene = SceneView(
            self.server,
            self.layout,
            plant.scenario.robots.count,
            plant.scenario.tasks.levels,
            phase=lambda: time.monotonic() - t0,
            build=False,  # after the panel (see SceneView.build)
        )
        sc = plant.scenario
        self.panel = Panel(
            self.server,
            self.scene,
            mode="live",
            title=f"{sc.name}, seed {runner.seed}, {sc.robots.count} robots (live)",
            speed=runner.speed,
            horizon_s=plant.horizon_s,
            levels=sc.tasks.levels,
            policies=sorted(available_policies()),
            policy=runner.policy_name,
            ghost_threshold_m=runner.ghost_threshold_m,
        )
        self.scene.build()
        self.panel.on_speed = _no_wait(runner.set_speed)  # the panel does not wait for them
        self.panel.on_paused = _no_wait(runner.set_paused)
        self.panel.on_threshold = _no_wait(runner.set_ghost_threshold)
        self.panel.on_policy = self._switch_policy
        self.panel.on_alarm = self._raise_alarm
        self.panel.on_ack = self._acknowledge
        self.panel.on_save = self._save_trace
        self.panel.on_restart = self._restart
        self.panel.pick.on_update(lambda _e: self._picking(bool(self.panel.pick.value)))
        self._click_cb: Callable | None = None
        self._name_points_on_click(skip=lambda: self._click_cb is not None)
        self._summary_shown = False
        self.saved: list[Path] = []  # the traces "save trace" wrote
        labels = self.layout.point_labels
        if hasattr(runner, "listen"):  # a bus fleet has no trace
            runner.listen(lambda ev: self.panel.log.feed(ev, labels))
            runner.listen(self.panel.tasks.feed)
        if hasattr(runner, "on_restart"):
            runner.on_restart(self._restarted)
        runner.subscribe(self._draw)

    def _now(self) -> float:
        return self.runner.view.now

    def _draw(self, frame: Frame) -> None:
        self.scene.apply(frame)
        runner = self.runner
        self.panel.show(
            frame,
            runner.history.samples,
            runner.paused,
            runner.failed,
            real_speed=getattr(runner, "real_speed", None),
            requested=runner.speed,
        )
        twin = getattr(runner, "twin", None)
        if twin is not None:
            self.panel.note_twin(twin_markdown(twin, frame, runner.ghost_threshold_m))
        if frame.finished and not self._summary_shown:
            self._summary_shown = True
            self.panel.show_summary(self._summary())

    def _summary(self) -> str:
        runner = self.runner
        fold = getattr(runner, "fold", None)
        metrics = fold.result() if fold is not None else None
        twin = getattr(runner, "twin", None)
        twin_figures = None
        if twin is not None:
            if runner.recorder.keep:
                twin_figures = twin.report.summary(runner.plant, twin.calibrator)
            else:
                twin_figures = {"syncs": twin.report.syncs, "syncs_lost": twin.report.lost}
        return summary_markdown(metrics, twin_figures)

    def _acknowledge(self, task: int) -> None:
        if self.panel.alarms.acknowledge(task):
            self.panel.log.add(self._now(), f"operator acknowledges alarm t{task}")
        frame = self.runner.last_frame
        if frame is not None:
            self.panel.refresh(frame)

    def _save_trace(self) -> None:
        runner = self.runner
        if not getattr(getattr(runner, "recorder", None), "keep", False):
            self.panel.note_summary("error: this run keeps no trace")
            return
        name = trace_file_name(runner.scenario.name, runner.seed, runner.policy_name)

        def run() -> Path:
            return save_trace(runner.trace_events, self.save_dir, name)

        def done(fut) -> None:
            err = fut.exception()
            if err is not None:
                self.panel.note_summary(f"error: trace not saved ({err})")
                return
            path = fut.result()
            self.saved.append(path)
            self.panel.log.add(self._now(), f"trace saved to {path}")
            self.panel.note_summary(f"saved to `{path}`")

        runner.submit(run).add_done_callback(done)

    def _restart(self) -> None:
        if not hasattr(self.runner, "restart"):  # a bus fleet: the master owns the run
            self.panel.note_summary("error: the run belongs to the master control")
            return

        def done(fut) -> None:
            err = fut.exception()
            if err is not None:
                self.panel.note_summary(f"error: not restarted ({err})")

        self.runner.restart().add_done_callback(done)

    def _restarted(self) -> None:
        """After the runner restarted (its thread): a clean panel for the new run."""
        self._summary_shown = False
        self.panel.reset()
        self.panel.log.add(0.0, f"run restarted (restart {self.runner.restarts})")
        self.runner.publish()

    def _switch_policy(self, name: str) -> None:
        if name == self.runner.policy_name:
            return

        def done(fut) -> None:
            err = fut.exception()
            t = self.runner.view.now
            if not err:
                self.panel.log.add(t, f"operator switches the allocator to {name}")
            self.panel.note_policy(
                f"error: {err}" if err else f"switched to **{name}** at t = {format_clock(t)}"
            )

        self.runner.set_policy(name).add_done_callback(done)

    def _raise_alarm(self, point: int) -> None:
        def done(fut) -> None:
            err = fut.exception()
            t = self.runner.view.now
            where = self.layout.point_labels[point] if 0 <= point < len(self.layout.points) else ""
            if err:
                text = f"error: {err}"
            else:
                text = f"alarm task {fut.result()} at {where}, t = {format_clock(t)}"
                self.panel.log.add(t, f"operator raises alarm t{fut.result()} at {where}")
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
        """Stop the plant's thread and the web server."""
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
            build=False,  # after the panel (see SceneView.build)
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
        self.scene.build()
        self._name_points_on_click()
        self.history = timeline.history()
        for ev in timeline.events:  # kinds, ends and preemptions of every task
            self.panel.tasks.feed(ev)
        self.log_lines = replay_log_lines(timeline.events, self.layout.point_labels)
        self._log_times = [t for t, _ in self.log_lines]
        self._summary_shown = False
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
        if t < self.t:  # the alarms and tasks closed since then are open again
            self.panel.alarms.clear()
            self.panel.tasks.clear()
        self.t = t

    def show(self, t: float) -> Frame:
        """Show the recorded run at time ``t`` (s): scene, panel, log; the frame shown."""
        frame = self.timeline.frame_at(t)
        self.scene.apply(frame)
        self._show_log(t)
        self.panel.show(frame, [m for m in self.history if m.t <= t])
        self.panel.show_time(t)
        if frame.finished and not self._summary_shown:
            self._summary_shown = True
            self.panel.show_summary(summary_markdown(self.timeline.run_metrics()))
        elif self._summary_shown and not frame.finished:  # sought back from the end
            self._summary_shown = False
            self.panel.hide_summary()
        self.frames_shown += 1
        return frame

    def _show_log(self, t: float) -> None:
        """The log as it stood at ``t``: the records before it."""
        k = bisect.bisect_left(self._log_times, t)
        log = self.panel.log
        shown = log.latest(1)
        last = self.log_lines[k - 1] if k else None
        if (shown[-1] if shown else None) != last or len(log) > k:
            log.clear()
            for when, text in self.log_lines[max(k - 50, 0) : k]:
                log.add(when, text)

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
        """Start the replay's playback thread."""
        self._thread = threading.Thread(target=self._loop, name="gastwin-replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop playback and the web server."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.server.stop()
