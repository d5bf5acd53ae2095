"""The live runner: the physical plant and its twin advanced in scaled real time in a
background thread, publishing a :class:`~web_viewer.frames.Frame` about 20 times a second.

The plant is stepped exactly as :func:`desim.twin.run_with_twin` steps it (decisions answered
by the allocator, the twin ticked at its own event times and after every decision), only cut
into slices that end at wall-clock targets: ``speed`` simulated seconds per wall second. So a
run watched in the browser leaves the same trace as ``python -m desim.scenario --twin`` with
the same scenario, policy and seed, as long as nobody raises an alarm or switches allocator.

Everything that changes the plant from outside (raise an alarm, switch the allocator, pause,
change speed) is a command put on a queue and carried out by the simulation thread between two
slices, never while SimPy is inside a step. Nothing here imports viser: the viewer subscribes
to frames with :meth:`LiveRunner.subscribe`.
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from concurrent.futures import Future
from typing import Any

from desim.metrics import MetricsFold
from desim.policy import Policy, make_policy, policy_changes, policy_label
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.station import StationMap
from desim.trace import Recorder, TraceEvent
from desim.twin import Twin
from desim.view import PlantView

from .console import SpeedGauge
from .frames import Frame, MetricsView, PathCache, live_frame

__all__ = ["LiveRunner", "MetricsHistory"]


class MetricsHistory:
    """The panel's time series: one sample of :class:`MetricsView` per ``every_s`` simulated
    seconds at most, thinned to every other sample when ``max_len`` is reached."""

    def __init__(self, every_s: float, max_len: int = 600):
        self.every_s = every_s
        self.max_len = max_len
        self.samples: list[MetricsView] = []

    def add(self, view: MetricsView) -> bool:
        """Keep ``view`` if it is ``every_s`` past the last sample; True if kept."""
        if self.samples and view.t < self.samples[-1].t + self.every_s:
            return False
        self.samples.append(view)
        if len(self.samples) > self.max_len:
            self.samples = self.samples[::2]
            self.every_s *= 2
        return True

    def clear(self) -> None:
        """Forget every sample (a restart)."""
        self.samples.clear()


class LiveRunner:
    """A physical plant of ``scenario`` with its twin, run by allocator ``policy_name``.

    ``speed``: simulated seconds per wall second (``math.inf``: as fast as it goes, for
    benchmarks). ``frame_hz``: frames published per wall second (0: none). ``ghost_threshold_m``: a
    robot's twin is drawn when it believes the robot more than this far off. ``keep_trace``:
    keep the run's records in memory (what "save trace" writes; a few hundred bytes a record).
    ``min_idle``: the share of each frame period the plant's thread sleeps even when it falls
    behind, so that the web server's thread is served. ``policy_params``: parameters of
    ``policy_name`` changed from its defaults (``--policy-set``; kept while that allocator
    runs, not given to another one switched to)."""

    def __init__(
        self,
        scenario: Scenario,
        policy_name: str,
        seed: int,
        *,
        speed: float = 60.0,
        frame_hz: float = 20.0,
        ghost_threshold_m: float = 0.5,
        station: StationMap | None = None,
        recorder: Recorder | None = None,
        keep_trace: bool = True,
        min_idle: float = 0.2,
        policy_params: Mapping[str, Any] | None = None,
    ):
        self.scenario = scenario
        self.seed = seed
        self.policy_name = policy_name
        # PolicyError on an unknown name or parameter, before anything else
        self._policy_params = (policy_name, policy_changes(policy_name, policy_params or {}))
        self.keep_trace = keep_trace
        self._make_policy(policy_name)  # PolicyError on an unknown name, before anything else
        self._station = station
        self._listeners: list[Callable[[TraceEvent], None]] = []
        self._restart_subscribers: list[Callable[[], None]] = []
        self.speed = float(speed)
        self.frame_hz = float(frame_hz)
        self.ghost_threshold_m = float(ghost_threshold_m)
        self.paused = False
        self.failed = ""  # what stopped the plant, if anything went wrong in its thread
        self.frames_published = 0
        self.restarts = 0
        self.last_frame: Frame | None = None
        self.max_lag_frames = 4  # a slice covers at most this many frame periods (see _loop)
        self.unthrottled_slice_s = 60.0  # simulated seconds per slice at speed inf
        # share of each frame period the plant thread leaves idle even when behind, so that
        # the web server's thread gets the interpreter (a browser joining late is served)
        self.min_idle = float(min_idle)
        self.gauge = SpeedGauge()
        self._commands: queue.SimpleQueue[tuple[Callable[[], Any], Future]] = queue.SimpleQueue()
        self._subscribers: list[Callable[[Frame], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reanchor = True
        self._anchor = (0.0, 0.0)  # (wall clock, plant time) the scaled clock counts from
        self._build(recorder)

    def _build(self, recorder: Recorder | None) -> None:
        """A fresh plant and twin at t = 0 (the constructor, and :meth:`restart`)."""
        scenario = self.scenario
        self.policy = self._make_policy(self.policy_name)
        twin_policy = self._make_policy(self.policy_name)
        self.fold = MetricsFold()
        if recorder is None:
            # kept (not streamed): "save trace" writes it; run_end gets its digest at the end
            name = self.policy_name
            label = policy_label(name, self._params_of(name))
            recorder = Recorder(keep=self.keep_trace, digest=False, allocator=label)
        self.recorder = recorder
        self.recorder.listen(self.fold.feed)
        for fn in self._listeners:
            self.recorder.listen(fn)
        self.plant = Simulation(
            scenario, seed=self.seed, recorder=self.recorder, station=self._station
        )
        self._station = self.plant.station
        self.twin = Twin(self.plant, twin_policy)
        self.plant.use_estimates(self.twin.estimates())
        self.history = MetricsHistory(every_s=max(scenario.horizon.horizon_s / 500.0, 5.0))
        self._paths = PathCache()
        self.gauge.reset()
        self._reanchor = True

    def _params_of(self, name: str) -> dict[str, Any]:
        owner, params = self._policy_params
        return params if name == owner else {}

    def _make_policy(self, name: str) -> Policy:
        policy = make_policy(name, self.scenario, **self._params_of(name))
        policy.reset(self.seed)
        return policy

    # ------------------------------------------------------------------ stepping
    def step_to(self, until: float, deadline: float | None = None) -> bool:
        """Advance plant and twin to simulated time ``until`` (or the horizon), exactly as
        :func:`desim.twin.run_with_twin` would pass through that interval. With ``deadline``
        (a ``time.perf_counter()`` value) it may stop early, after a decision: False then, and
        the next call carries on as if it had not stopped."""
        plant, twin = self.plant, self.twin
        while not plant.finished:
            stop = twin.next_event_t()
            limit = until if stop is None else min(stop, until)
            decision = plant.run_until_decision(limit)
            if decision is None:
                if plant.finished:
                    return True
                if stop is not None and plant.now >= stop:
                    twin.tick()
                    continue
                return True  # reached ``until``
            plant.answer(decision, self.policy.act(decision))
            twin.tick(on_decision=True)
            plant.use_estimates(twin.estimates())
            if deadline is not None and time.perf_counter() > deadline:
                return False
        return True

    def frame(self) -> Frame:
        """The frame of the plant now (the twin brought to the plant's time first)."""
        now = self.plant.now
        self.twin.predict_to(now)
        return live_frame(
            self.plant.view,
            self.twin.sim.view,
            self.ghost_threshold_m,
            metrics=self.fold.result(end_t=now),
            paths=self._paths,
        )

    def publish(self) -> Frame:
        """Build the frame now, keep a history sample, hand it to every subscriber."""
        frame = self.frame()
        self.gauge.add(time.perf_counter(), frame.t)
        if frame.metrics is not None:
            self.history.add(frame.metrics)
        self.last_frame = frame
        for fn in list(self._subscribers):
            fn(frame)
        self.frames_published += 1
        return frame

    def subscribe(self, fn: Callable[[Frame], None]) -> None:
        """Call ``fn(frame)`` in the simulation thread for every published frame."""
        self._subscribers.append(fn)

    def listen(self, fn: Callable[[TraceEvent], None]) -> None:
        """Call ``fn(record)`` for every trace record of the plant, across restarts."""
        self._listeners.append(fn)
        self.recorder.listen(fn)

    def on_restart(self, fn: Callable[[], None]) -> None:
        """Call ``fn()`` in the simulation thread after every :meth:`restart`."""
        self._restart_subscribers.append(fn)

    @property
    def view(self) -> PlantView:
        """The running plant, read-only (:class:`desim.view.PlantView`; a restart's new plant
        from then on)."""
        return self.plant.view

    @property
    def real_speed(self) -> float | None:
        """Simulated seconds per wall second over the last few seconds (None: not known)."""
        return self.gauge.real()

    @property
    def trace_events(self) -> list[TraceEvent]:
        """The records of the run so far (empty unless ``keep_trace``)."""
        return list(self.recorder.events)

    # ------------------------------------------------------------------ commands
    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn()`` in the simulation thread between two slices; its result (or exception)
        arrives in the returned future. Without a running thread, :meth:`drain` runs it."""
        future: Future = Future()
        self._commands.put((fn, future))
        return future

    def drain(self) -> int:
        """Carry out the queued commands now (the simulation thread calls this)."""
        done = 0
        while True:
            try:
                fn, future = self._commands.get_nowait()
            except queue.Empty:
                return done
            try:
                future.set_result(fn())
            except Exception as err:  # reported to whoever submitted it
                future.set_exception(err)
            done += 1

    def raise_alarm(self, point: int) -> Future:
        """Inject an emergent task at inspection point ``point``; the future gets its task id."""

        def run() -> int:
            if self.plant.finished:
                raise ValueError("the run has reached its horizon")
            return self.plant.add_task(point, "alarm").id

        return self.submit(run)

    def set_policy(self, name: str) -> Future:
        """Switch the plant's allocator (and the twin's) to ``name`` from the next decision."""

        def run() -> str:
            plant_policy, twin_policy = self._make_policy(name), self._make_policy(name)
            self.policy, self.twin.policy, self.policy_name = plant_policy, twin_policy, name
            return name

        return self.submit(run)

    def set_speed(self, speed: float) -> Future:
        """Set the simulated seconds per wall second (positive), in the plant's thread."""
        if not speed > 0:
            raise ValueError(f"speed: {speed} is not positive")

        def run() -> float:
            self.speed, self._reanchor = float(speed), True
            self.gauge.reset()
            return self.speed

        return self.submit(run)

    def set_paused(self, paused: bool) -> Future:
        """Pause or resume the plant, in its thread."""

        def run() -> bool:
            self.paused, self._reanchor = bool(paused), True
            self.gauge.reset()
            return self.paused

        return self.submit(run)

    def restart(self) -> Future:
        """Start the run again from t = 0: same scenario and seed, the allocator now chosen,
        a fresh recorder (the listeners of :meth:`listen` carry over, not the recorder's own).
        The future gets the number of restarts so far."""

        def run() -> int:
            self._build(None)
            self.failed = ""
            self.restarts += 1
            for fn in list(self._restart_subscribers):
                fn()
            return self.restarts

        return self.submit(run)

    def set_ghost_threshold(self, metres: float) -> Future:
        """Set the ghost threshold (m), in the plant's thread."""

        def run() -> float:
            self.ghost_threshold_m = float(metres)
            return self.ghost_threshold_m

        return self.submit(run)

    # ------------------------------------------------------------------ the thread
    def start(self) -> None:
        """Run in a daemon thread until :meth:`stop` (the plant keeps going with or without
        browsers; after the horizon, frames keep coming so the view stays live)."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="gastwin-plant", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the plant's thread (waits ``timeout`` s)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        """Whether the plant's thread is running."""
        return self._thread is not None and self._thread.is_alive()

    def _loop(self) -> None:
        frames = self.frame_hz > 0  # 0: no frames at all (the benchmark's bare plant)
        period = 1.0 / self.frame_hz if frames else 0.05
        self._anchor = (time.perf_counter(), self.plant.now)
        next_frame = time.perf_counter()
        while not self._stop.is_set():
            try:
                self.drain()
                self._advance(period)
                if time.perf_counter() >= next_frame:
                    if frames:
                        self.publish()
                    next_frame = max(next_frame + period, time.perf_counter() - period)
            except Exception as err:  # keep serving the last state; say what went wrong
                traceback.print_exc(file=sys.stderr)
                self.failed = f"{type(err).__name__}: {err}"
                self.paused = True
                next_frame = time.perf_counter() + period
            if math.isfinite(self.speed) or self.paused or self.plant.finished:
                idle = self.min_idle * period if frames else 0.0
                self._stop.wait(max(idle, next_frame - time.perf_counter()))

    def _advance(self, period: float) -> None:
        """One slice of plant towards where the wall clock says it should be."""
        wall = time.perf_counter()
        if self._reanchor:
            self._anchor, self._reanchor = (wall, self.plant.now), False
        if self.paused or self.plant.finished:
            return
        now = self.plant.now
        if math.isinf(self.speed):
            target = now + self.unthrottled_slice_s
        else:
            anchor_wall, anchor_sim = self._anchor
            target = anchor_sim + self.speed * (wall - anchor_wall)
            # a slice covers at most max_lag_frames frames of plant time: a plant that cannot
            # keep up falls behind the wall clock instead of stalling the frames
            cap = now + self.speed * period * self.max_lag_frames
            if target > cap:
                target, self._anchor = cap, (wall, cap)
        target = min(target, self.plant.horizon_s)
        # a slow plant (a costly twin sync at every decision) must not starve the frames
        # either: stop after the decision that overruns this frame's time, and let the clock
        # fall behind rather than owe the lost time
        if target > now and not self.step_to(target, deadline=wall + period):
            self._anchor = (time.perf_counter(), self.plant.now)
