"""The digital twin: a model of the plant kept in step with it (MODEL.md section 9).

The physical plant is a :class:`~desim.sim.Simulation` with noise and faults: the ground
truth. The :class:`Twin` is the same code run with the fleet manager's estimates and no noise,
rebuilt from a physical snapshot at every sync (every ``twin.sync_s`` seconds, or at every
decision epoch) and running on its own prediction in between. A sync may arrive late
(``sync_latency_s``: the twin rebuilds from the older snapshot and predicts forward to now) or
be lost (``sync_loss``, drawn from the ``sync`` RNG stream). Between syncs the twin generates
no tasks and no faults (it cannot know them); it answers its own decision epochs with its own
instance of the plant's policy.

The twin's :class:`Calibrator` estimates speed, energy per metre and the service-time factor
of each task kind from the legs and inspections the physical robots report (exponential moving
averages); the twin and everything forked from it run on those estimates, and the plant's
allocators see them as the plant's :class:`~desim.sim.Estimates`.

:func:`run_with_twin` drives a physical plant and its twin together and returns both.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from desim.metrics import RunMetrics
from desim.policy import Policy
from desim.rng import stream
from desim.scenario import Scenario
from desim.sim import Estimates, Simulation
from desim.trace import (
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Recorder,
    Sync,
    TaskArrived,
    TraceEvent,
)

__all__ = ["Calibrator", "Twin", "TwinReport", "run_with_twin"]


class Calibrator:
    """Moving-average estimates of speed (m/s), energy per metre (Wh/m) and service factors.

    Fed with the physical trace records: a completed leg gives one observation of speed
    (length / duration) and of energy per metre; an inspection start gives one of its kind's
    service factor (actual / nominal time). ``history`` keeps (t, speed, wh_per_m) per update.
    """

    def __init__(self, scenario: Scenario, rate: float):
        self.rate = rate
        self.speed_mps = scenario.robots.speed_mps
        self.move_wh_per_m = scenario.robots.move_wh_per_m
        self.service_factor: dict[str, float] = {}
        self.history: list[tuple[float, float, float]] = []
        self._leg_start: dict[int, float] = {}
        self._kind: dict[int, str] = {}

    def _ema(self, old: float, new: float) -> float:
        return old + self.rate * (new - old)

    def feed(self, ev: TraceEvent) -> None:
        """Learn from one plant record (legs and inspections as the robots report them)."""
        if isinstance(ev, LegStart):
            self._leg_start[ev.robot] = ev.t
        elif isinstance(ev, LegEnd):
            start = self._leg_start.pop(ev.robot, None)
            if start is not None and not ev.interrupted and ev.distance_m > 0 and ev.t > start:
                self.speed_mps = self._ema(self.speed_mps, ev.distance_m / (ev.t - start))
                self.move_wh_per_m = self._ema(self.move_wh_per_m, ev.energy_wh / ev.distance_m)
                self.history.append((ev.t, self.speed_mps, self.move_wh_per_m))
        elif isinstance(ev, TaskArrived):
            self._kind[ev.task] = ev.task_kind
        elif isinstance(ev, InspectStart) and ev.nominal_s > 0:
            kind = self._kind.get(ev.task)
            if kind is not None:
                old = self.service_factor.get(kind, 1.0)
                self.service_factor[kind] = self._ema(old, ev.service_s / ev.nominal_s)
        elif isinstance(ev, InspectEnd) and ev.completed:
            self._kind.pop(ev.task, None)

    def estimates(self) -> Estimates:
        """The current estimates of speed, energy per metre and service factors."""
        return Estimates(self.speed_mps, self.move_wh_per_m, dict(self.service_factor))


@dataclass
class TwinReport:
    """What the twin measured: tracking errors before each sync, forecast and calibration."""

    syncs: int = 0
    lost: int = 0
    errors: list[tuple[float, float, float]] = field(default_factory=list)  # (t, m, Wh) pre-sync
    after_sync: list[tuple[float, float, float]] = field(default_factory=list)
    forecast: dict[int, float] = field(default_factory=dict)  # task -> predicted finish t

    def summary(self, physical: Simulation, calibrator: Calibrator) -> dict[str, Any]:
        """The twin's tracking errors and sync counts as a flat dict of figures."""
        pos = [e[1] for e in self.errors]
        bat = [e[2] for e in self.errors]
        finished = {
            ev.task: ev.t
            for ev in physical.recorder.events
            if isinstance(ev, InspectEnd) and ev.completed
        }
        gaps = [abs(finished[t] - p) / 60.0 for t, p in self.forecast.items() if t in finished]
        sc = physical.scenario
        true_speed = sc.robots.speed_mps * (1 + sc.noise.speed_bias)
        true_wh = sc.robots.move_wh_per_m * (1 + sc.noise.energy_bias)
        return {
            "syncs": self.syncs,
            "syncs_lost": self.lost,
            "position_err_m_mean": float(np.mean(pos)) if pos else 0.0,
            "position_err_m_max": float(np.max(pos)) if pos else 0.0,
            "battery_err_wh_mean": float(np.mean(bat)) if bat else 0.0,
            "battery_err_wh_max": float(np.max(bat)) if bat else 0.0,
            "completion_forecast_err_min": float(np.mean(gaps)) if gaps else 0.0,
            "completion_forecasts": len(gaps),
            "speed_estimate_mps": calibrator.speed_mps,
            "speed_estimate_err_pct": 100.0 * abs(calibrator.speed_mps - true_speed) / true_speed,
            "energy_estimate_wh_per_m": calibrator.move_wh_per_m,
            "energy_estimate_err_pct": 100.0 * abs(calibrator.move_wh_per_m - true_wh) / true_wh
            if true_wh
            else 0.0,
        }


class Twin:
    """A twin of ``physical``, predicting with ``policy`` (its own instance, already reset)."""

    def __init__(self, physical: Simulation, policy: Policy, seed: int | None = None):
        self.physical = physical
        self.spec = physical.scenario.twin
        self.policy = policy
        self.calibrator = Calibrator(physical.scenario, self.spec.calibration_rate)
        if self.spec.calibrate:
            physical.recorder.listen(self.calibrator.feed)
        self.report = TwinReport()
        self._rng = stream(physical.seed if seed is None else seed, "sync")
        self._pending: deque[tuple[float, Any]] = deque()
        self.next_sync_t = physical.env.now if self.spec.sync_s is not None else math.inf
        self.sim = self._rebuild(physical.snapshot())

    # ------------------------------------------------------------------ model
    def close(self) -> None:
        """Stop listening to the plant's reports (a twin that is replaced or discarded)."""
        self.physical.recorder.unlisten(self.calibrator.feed)

    def estimates(self) -> Estimates:
        """The estimates the fleet manager plans with: calibrated from the syncs, or nominal."""
        if self.spec.calibrate:
            return self.calibrator.estimates()
        return Estimates.nominal(self.physical.scenario)

    def _rebuild(self, snapshot) -> Simulation:
        return Simulation.from_snapshot(
            snapshot,
            self.physical.scenario,
            physical=False,
            station=self.physical.station,
            recorder=Recorder(keep=False, digest=False),
            estimates=self.estimates(),
            arrivals=False,
            faults=False,
        )

    def predict_to(self, t: float) -> None:
        """Run the twin's own prediction forward to time ``t``."""
        if t > self.sim.env.now:
            self.sim.advance(t, self.policy)

    def error(self) -> tuple[float, float]:
        """Mean position error (m) and battery error (Wh) of the twin against the plant now."""
        pos, bat = [], []
        for rp, rt in zip(self.physical.robots, self.sim.robots, strict=True):
            (xp, yp), (xt, yt) = self.physical.position_now(rp), self.sim.position_now(rt)
            pos.append(math.hypot(xp - xt, yp - yt))
            bat.append(abs(self.physical.battery_now(rp) - self.sim.battery_now(rt)))
        return float(np.mean(pos)), float(np.mean(bat))

    # ------------------------------------------------------------------ sync
    def next_event_t(self) -> float | None:
        """When the runner must call :meth:`tick` even without a decision (or None)."""
        t = min(self.next_sync_t, self._pending[0][0] if self._pending else math.inf)
        return t if math.isfinite(t) else None

    def tick(self, on_decision: bool = False) -> None:
        """Bring the twin to the plant's time; send a snapshot if a sync is due; apply any
        snapshot that has arrived (unless the link loses it)."""
        now = self.physical.env.now
        self.predict_to(now)
        due = on_decision if self.spec.sync_s is None else now >= self.next_sync_t
        if due:
            self._pending.append((now + self.spec.sync_latency_s, self.physical.snapshot()))
            if self.spec.sync_s is not None:
                for _ in range(64):  # as before for a few periods; a long gap is jumped
                    if self.next_sync_t > now:
                        break
                    self.next_sync_t += self.spec.sync_s
                else:
                    skipped = math.floor((now - self.next_sync_t) / self.spec.sync_s) + 1
                    self.next_sync_t += max(skipped, 0) * self.spec.sync_s
                    while self.next_sync_t <= now:  # rounding: at most a step or two
                        self.next_sync_t += self.spec.sync_s
        while self._pending and self._pending[0][0] <= now:
            _, snapshot = self._pending.popleft()
            self._deliver(snapshot, now)

    def sync_now(self) -> None:
        """Rebuild the twin from the plant's state now (a lossless, instant sync)."""
        now = self.physical.env.now
        self.predict_to(now)
        pos, bat = self.error()
        self.report.errors.append((now, pos, bat))
        self.physical.recorder.emit(Sync(now, now, False, pos, bat))
        self.report.syncs += 1
        self.sim = self._rebuild(self.physical.snapshot())

    def _deliver(self, snapshot, now: float) -> None:
        pos, bat = self.error()
        self.report.errors.append((now, pos, bat))
        lost = bool(self._rng.random() < self.spec.sync_loss)
        self.physical.recorder.emit(Sync(now, snapshot.t, lost, pos, bat))
        if lost:
            self.report.lost += 1
            return
        self.report.syncs += 1
        self.sim = self._rebuild(snapshot)
        self.predict_to(now)
        self.report.after_sync.append((now, *self.error()))
        if self.spec.forecast_s > 0:
            self._forecast_completions(now)

    def _forecast_completions(self, now: float) -> None:
        """Predicted finish times of the open tasks not yet forecast (first forecast kept)."""
        new = [tid for tid in self.sim.tasks if tid not in self.report.forecast]
        if not new:
            return
        recorder = Recorder(keep=True, digest=False)
        ahead = self.sim.fork(recorder=recorder)
        ahead.advance(now + self.spec.forecast_s, self.policy)
        wanted = set(new)
        for ev in recorder.events:
            if isinstance(ev, InspectEnd) and ev.completed and ev.task in wanted:
                self.report.forecast[ev.task] = ev.t

    # ------------------------------------------------------------------ what-if
    def fork(
        self, arrivals: str = "off", seed: int = 0, recorder: Recorder | None = None
    ) -> Simulation:
        """An independent copy of the twin to run ahead. ``arrivals``: "off" (no new tasks),
        "sample" (new tasks from streams seeded with ``seed``) or "replay" (the plant's own
        streams as of the last sync: an oracle, for testing the model)."""
        if arrivals not in ("off", "sample", "replay"):
            raise ValueError(f"arrivals: '{arrivals}' is not one of off, sample, replay")
        ahead = Simulation.from_snapshot(
            self.sim.snapshot(),
            self.physical.scenario,
            physical=False,
            station=self.sim.station,
            recorder=recorder,
            estimates=self.sim.estimates,
            arrivals=False,
            faults=False,
        )
        if arrivals != "off":
            if (
                arrivals == "replay"
                and min(ahead.next_routine_t, ahead.next_emergent_t) < ahead.env.now
            ):
                raise ValueError("arrivals='replay' needs a fork right after a sync (see sync_now)")
            if arrivals == "sample":
                ahead.resample_arrivals(seed)
            else:
                ahead.start_arrivals()
        return ahead

    def lookahead(
        self, policy: Policy, horizon_s: float, arrivals: str = "sample", seed: int = 0
    ) -> tuple[RunMetrics, list[TraceEvent]]:
        """Fork and run ``horizon_s`` ahead under ``policy``: (predicted metrics, records)."""
        recorder = Recorder(keep=True, digest=False)
        ahead = self.fork(arrivals=arrivals, seed=seed, recorder=recorder)
        ahead.advance(ahead.env.now + horizon_s, policy)
        return ahead.metrics(), recorder.events


def run_with_twin(
    scenario: Scenario,
    policy: Policy,
    twin_policy: Policy,
    seed: int,
    recorder: Recorder | None = None,
) -> tuple[Simulation, Twin]:
    """Run the physical plant to its horizon with ``policy``, its twin kept in step."""
    physical = Simulation(scenario, seed=seed, recorder=recorder)
    twin = Twin(physical, twin_policy)
    physical.use_estimates(twin.estimates())
    while True:
        decision = physical.run_until_decision(twin.next_event_t())
        if decision is None:
            if physical.finished:
                break
            twin.tick()
            continue
        physical.answer(decision, policy.act(decision))
        twin.tick(on_decision=True)
        physical.use_estimates(twin.estimates())  # the allocators see the calibrated model
    return physical, twin
