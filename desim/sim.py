"""The plant: one explicit simulation object per run (docs/ARCHITECTURE.md habits 1, 2, 17).

Build a :class:`Simulation` from a scenario and a seed, then drive it with any allocator::

    sim = Simulation(scenario, seed=7)
    while (d := sim.run_until_decision()) is not None:
        sim.answer(d, policy.act(d))
    metrics = sim.metrics()

The physical plant (``physical=True``) perturbs each leg's speed and energy and each service
time by (1 + eps), eps ~ N(0, sigma), on top of the scenario's systematic biases; a twin
(``physical=False``) runs the same code on its estimates without noise. Allocators always see
the *estimates* (nominal values unless a twin's calibration set them): feasibility, candidate
distances and times are what the fleet manager believes, not the truth.

Modelling choices where MODEL.md is silent (each a scenario parameter where it matters):
robots do not collide or block each other; a robot travels from its current point to the
nearer of its last and next path cells, then along the exact shortest path; an idle robot with
an empty queue and a battery below ``robots.auto_charge_frac`` goes to charge by itself; a robot
whose battery runs empty stops (fault ``battery_empty``) and returns after ``faults.repair_s``
with a swapped full battery; energy of an activity is accounted when it ends (pro rata when
interrupted), and activities still running at the horizon are not counted.
"""

from __future__ import annotations

import dataclasses
import math
from bisect import bisect_right
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import simpy

from desim.activities import Activities
from desim.decision import Decision
from desim.engine import ORDER_ARRIVAL, ORDER_FAULT, ORDER_HORIZON, ORDER_ROBOT, PlantEnv
from desim.epochs import Epochs
from desim.queues import EnergyDeficit, QueueState, TaskQueue
from desim.records import Counters, RobotRecord, Status, Task, TaskState
from desim.rng import stream
from desim.scenario import Scenario, scenario_digest
from desim.snapshot import Snapshot, restore_into, take_snapshot
from desim.station import StationMap, build_station
from desim.trace import (
    Dropped,
    Recorder,
    RunEnd,
    RunStart,
    TaskArrived,
    TaskCarried,
)
from desim.view import PlantView

if TYPE_CHECKING:
    from desim.metrics import RunMetrics
    from desim.policy import Policy

__all__ = ["Estimates", "Simulation", "point_cdf"]


def point_cdf(p: list[float]) -> np.ndarray:
    """The table ``numpy.random.Generator.choice(len(p), p=p)`` draws from: it takes the
    cumulative sum of ``p`` divided by its last entry and returns the index where one
    ``random()`` draw falls (``searchsorted(..., side="right")``). Drawing with it gives the
    same index and leaves the generator in the same state (tests/desim/test_hot_path.py),
    without the checks and the sum over every point that ``choice`` repeats at each call."""
    cdf = np.asarray(p, dtype=np.float64).cumsum()
    cdf /= cdf[-1]
    cdf.flags.writeable = False
    return cdf


@dataclass(frozen=True)
class Estimates:
    """What the fleet manager believes: speed (m/s), energy per metre (Wh/m), and a factor on
    the nominal service time of each task kind (missing kinds: 1.0)."""

    speed_mps: float
    move_wh_per_m: float
    service_factor: dict[str, float] = field(default_factory=dict)

    @classmethod
    def nominal(cls, scenario: Scenario) -> Estimates:
        """The scenario's own values: what a fleet manager believes before any calibration."""
        return cls(scenario.robots.speed_mps, scenario.robots.move_wh_per_m)

    def service_s(self, task: Task) -> float:
        """Estimated service time (s) left of ``task``: its remaining service by its kind's factor."""
        return task.remaining_s * self.service_factor.get(task.kind, 1.0)


class Simulation(Activities, Epochs):
    """A running plant. ``recorder`` receives every trace record (a fresh in-memory one if None);
    ``station`` may be shared between simulations of the same scenario (it is read-only)."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int | None = None,
        *,
        physical: bool = True,
        recorder: Recorder | None = None,
        station: StationMap | None = None,
        estimates: Estimates | None = None,
        arrivals: bool = True,
        faults: bool = True,
        _restore_at: float | None = None,
    ):
        # ``_restore_at`` (private, for from_snapshot only): an unstarted plant at that time,
        # with no robots, tasks, streams or processes yet, for a snapshot to be restored into
        start = _restore_at is None
        t0 = 0.0 if _restore_at is None else _restore_at
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.physical = physical
        self.station = station if station is not None else build_station(scenario)
        self.recorder = recorder if recorder is not None else Recorder()
        self.estimates = estimates if estimates is not None else Estimates.nominal(scenario)
        self.env = PlantEnv(initial_time=float(t0))
        self.horizon_s = scenario.horizon.horizon_s
        self.queue = TaskQueue(scenario.tasks.levels)
        self.deficit = EnergyDeficit(scenario.energy.budget_wh_per_slot, scenario.horizon.slot_s)
        self.tasks: dict[int, Task] = {}
        self.robots: list[RobotRecord] = []
        self.docks = [simpy.Resource(self.env, capacity=1) for _ in self.station.docks]
        # a plant restored from a snapshot gets its streams from it (restore_into)
        self.rng = (
            {name: stream(self.seed, name) for name in ("routine", "emergent", "noise")}
            if start
            else {}
        )
        self.fault_rng = (
            [stream(self.seed, "faults", i) for i in range(scenario.robots.count)] if start else []
        )
        weights = [p.weight for p in self.station.points]
        self._point_p = [w / sum(weights) for w in weights]  # inspection weights, normalised once
        self._point_cdf = point_cdf(self._point_p)
        self._point_cdf_list = self._point_cdf.tolist()  # bisect on a list: no array boxing
        self.next_task_id = 0
        self.next_routine_t = math.inf
        self.next_emergent_t = math.inf
        self.generated = 0
        self.completed = 0
        self.energy_wh = 0.0
        self._backlog_min = 0.0
        self._backlog_t = float(t0)
        self.finished = False
        self.preempt_requests: list[tuple[int, int]] = []
        # False once a scan found no idle robot, True again when one becomes idle
        # (Activities._become_idle): the steps in between skip the scan (Epochs._next_decision)
        self.maybe_idle = True
        self.decisions = 0
        self.arrivals_on = arrivals
        self.faults_on = faults
        self.view = PlantView(self)  # what decisions hand allocators: reads only
        if start:
            self._start_fresh()

    def use_estimates(self, estimates: Estimates) -> None:
        """The fleet manager's model the allocators see from now on (a twin's calibration:
        :func:`desim.twin.run_with_twin`, the live view)."""
        self.estimates = estimates

    @property
    def now(self) -> float:
        """The plant's clock (s): ``env.now``, which code outside desim reads through this."""
        return self.env.now

    # ------------------------------------------------------------------ construction
    def _start_fresh(self) -> None:
        sc = self.scenario
        self._emit_run_start()
        cap = sc.robots.battery_wh
        for i in range(sc.robots.count):
            dock = self.station.docks[i % len(self.station.docks)]
            x, y = self.station.grid.cell_center_xy(dock)
            r = RobotRecord(i, Status.IDLE, x, y, dock, cap * sc.robots.initial_battery_frac)
            if sc.faults.mtbf_s is not None:
                r.next_fault_t = float(self.fault_rng[i].exponential(sc.faults.mtbf_s))
            self.robots.append(r)
        if sc.tasks.routine_rate_per_min > 0:
            self.next_routine_t = self._interarrival("routine", sc.tasks.routine_rate_per_min)
        if sc.tasks.emergent.rate_per_min > 0:
            self.next_emergent_t = self._interarrival("emergent", sc.tasks.emergent.rate_per_min)
        self._start_processes()

    def _emit_run_start(self) -> None:
        sc = self.scenario
        self.recorder.emit(
            RunStart(
                self.env.now,
                sc.name,
                self.seed,
                sc.robots.count,
                sc.tasks.levels,
                self.horizon_s,
                sc.horizon.slot_s,
                sc.robots.battery_wh,
                sc.lyapunov.w_energy,
                sc.lyapunov.w_time,
                sc.lyapunov.time_weight_wh_per_min,
                sc.energy.budget_wh_per_slot,
                self.physical,
                scenario_digest=scenario_digest(sc),
            )
        )

    def _start_processes(self) -> None:
        """Start one driver per robot, the arrival and fault processes, and the horizon."""
        env = self.env
        if self.finished:
            return
        horizon = env.at(max(self.horizon_s, env.now), ORDER_HORIZON)
        horizon.callbacks.append(lambda _ev: self._finish())
        for r in self.robots:
            r.process = env.process(self._robot_driver(r))
            if r.status is Status.IDLE and r.hold_until_t > env.now:
                self._hold_timer(r)
            if self.faults_on and math.isfinite(r.next_fault_t):
                env.process(self._faults(r))
        if self.arrivals_on:
            self._start_arrivals()
        for task in sorted(self.tasks.values(), key=lambda t: t.id):
            self._watch_deadline(task)  # the watch was set at arrival: any open task has one

    def _start_arrivals(self) -> None:
        if math.isfinite(self.next_routine_t):
            self.env.process(self._arrivals(emergent=False))
        if math.isfinite(self.next_emergent_t):
            self.env.process(self._arrivals(emergent=True))

    def start_arrivals(self) -> None:
        """Turn task arrivals on in a plant built with ``arrivals=False`` (from the saved
        next-arrival times and streams)."""
        if not self.arrivals_on:
            self.arrivals_on = True
            self._start_arrivals()

    def resample_noise(self, seed: int) -> None:
        """Draw this plant's future travel and service noise from ``seed``'s stream: a twin's
        fork samples the realised noise it cannot know (the same ``seed``, the same draws)."""
        self.rng["noise"] = stream(seed, "noise")

    def resample_arrivals(self, seed: int) -> None:
        """Draw this plant's future task arrivals afresh from ``seed``'s streams and turn
        arrivals on: a twin or a what-if fork cannot know the real future, so it samples
        one (the same ``seed`` gives the same future: common random numbers across forks)."""
        tasks = self.scenario.tasks
        self.rng["routine"] = stream(seed, "routine")
        self.rng["emergent"] = stream(seed, "emergent")
        self.next_routine_t = self.next_emergent_t = math.inf
        if tasks.routine_rate_per_min > 0:
            self.next_routine_t = self._interarrival("routine", tasks.routine_rate_per_min)
        if tasks.emergent.rate_per_min > 0:
            self.next_emergent_t = self._interarrival("emergent", tasks.emergent.rate_per_min)
        self.start_arrivals()

    # ------------------------------------------------------------------ processes
    def _robot_driver(self, r: RobotRecord):
        """Drive robot ``r`` from its record: wait for the end of its current activity."""
        env = self.env
        order = ORDER_ROBOT + r.id
        while True:
            try:
                st = r.status
                if st is Status.TRAVELLING or st is Status.TO_DOCK:
                    yield env.at(r.leg_end_t, order)
                    self._finish_leg(r)
                elif st is Status.INSPECTING:
                    yield env.at(r.service_end_t, order)
                    self._finish_inspection(r)
                elif st is Status.QUEUED:
                    yield r.dock_request
                    self._start_charge(r)
                elif st is Status.CHARGING:
                    yield env.at(r.charge_end_t, order)
                    self._finish_charge(r)
                elif st is Status.FAILED:
                    yield env.at(r.repair_end_t, order)
                    self._finish_repair(r)
                else:
                    r.wake = env.event()
                    yield r.wake
            except simpy.Interrupt:
                pass  # the record was already changed by whoever interrupted

    def _faults(self, r: RobotRecord):
        mtbf_s = self.scenario.faults.mtbf_s
        while math.isfinite(r.next_fault_t):
            yield self.env.at(r.next_fault_t, ORDER_FAULT + r.id)
            if r.status is not Status.FAILED:
                self._fail(r, "fault")
            assert mtbf_s is not None  # a next fault is drawn only when faults have an MTBF
            r.next_fault_t = r.repair_end_t + float(self.fault_rng[r.id].exponential(mtbf_s))

    def _arrivals(self, emergent: bool):
        env = self.env
        order = ORDER_ARRIVAL + int(emergent)
        while True:
            t = self.next_emergent_t if emergent else self.next_routine_t
            if not math.isfinite(t):
                return
            yield env.at(t, order)
            self._spawn(emergent)

    def _interarrival(self, name: str, rate_per_min: float) -> float:
        # exponential(scale) is scale * standard_exponential() in numpy, the same draw and
        # the same bits without the parameter checks (tests/desim/test_hot_path.py)
        return self.env.now + self.rng[name].standard_exponential() * (60.0 / rate_per_min)

    def _spawn(self, emergent: bool) -> None:
        """A Poisson arrival: draw the point (by inspection weight) and kind, then the next time."""
        name = "emergent" if emergent else "routine"
        gen = self.rng[name]
        points = self.station.points
        # gen.choice(len(points), p=self._point_p), without checking and summing p each time
        point = points[bisect_right(self._point_cdf_list, gen.random())]
        tasks = self.scenario.tasks
        if emergent:
            kind = "alarm"
            self.next_emergent_t = self._interarrival("emergent", tasks.emergent.rate_per_min)
        else:
            kinds = point.task_kinds
            # integers(1) is 0 and draws nothing: skipped
            kind = kinds[int(gen.integers(len(kinds)))] if len(kinds) > 1 else kinds[0]
            self.next_routine_t = self._interarrival("routine", tasks.routine_rate_per_min)
        self.add_task(point.id, kind)

    def add_task(self, point: int, kind: str = "alarm") -> Task:
        """Create a task now at inspection point ``point``: ``kind`` "alarm" makes an emergent
        task (priority K, deadline), any routine kind of the scenario a routine one. Used by the
        arrival processes, by tests, and by the viewer's "raise alarm"."""
        sc = self.scenario.tasks
        now = self.env.now
        if not 0 <= point < len(self.station.points):
            raise ValueError(
                f"point {point}: no such inspection point (0..{len(self.station.points) - 1})"
            )
        emergent = kind == "alarm"
        deadline: float | None
        if emergent:
            spec = sc.emergent
            priority, service, wh, deadline = (
                sc.levels,
                spec.service_s,
                spec.inspect_wh,
                now + spec.deadline_s,
            )
        elif kind in sc.kinds:
            spec_k = sc.kinds[kind]
            priority, service, wh = spec_k.priority, spec_k.service_s, spec_k.inspect_wh
            deadline = now + sc.routine_deadline_s if sc.routine_deadline_s else None
        else:
            raise ValueError(f"task kind '{kind}': not 'alarm' nor one of {sorted(sc.kinds)}")
        task = Task(
            self.next_task_id, point, kind, priority, now, service, wh, deadline, emergent, service
        )
        self.next_task_id += 1
        self.generated += 1
        self._backlog_tick()
        self.tasks[task.id] = task
        self.queue.push(task)
        self.recorder.emit(
            TaskArrived(now, task.id, point, kind, priority, service, deadline, emergent)
        )
        self._watch_deadline(task)
        for r in self.robots:  # a new task ends every "wait"
            if r.hold_until_t > now:
                r.hold_until_t = now
        if emergent and sc.preempt and not self._idle_robots():
            self._request_preemption(task)
        return task

    def _watch_deadline(self, task: Task) -> None:
        if not (self.scenario.tasks.drop_late and task.deadline_t is not None):
            return
        if task.deadline_t >= self.horizon_s:
            return
        if task.deadline_t < self.env.now:
            return  # restored past its deadline: the original plant's watch has already fired
        ev = self.env.at(task.deadline_t, ORDER_ARRIVAL + 2)
        task_id = task.id
        ev.callbacks.append(lambda _ev: self._drop_if_waiting(task_id))

    def _drop_if_waiting(self, task_id: int) -> None:
        task = self.tasks.get(task_id)
        if task is None or task.state is not TaskState.WAITING:
            return
        self.queue.remove(task)
        task.state = TaskState.DROPPED
        self._backlog_tick()
        del self.tasks[task_id]
        self.recorder.emit(Dropped(self.env.now, task_id))

    def _finish(self) -> None:
        now = self.env.now
        for r in self.robots:
            if r.status is Status.IDLE:
                self._close_idle(r, now)
        self.finished = True
        self.recorder.emit(RunEnd(now))

    # ------------------------------------------------------------------ decisions
    def run_until_decision(self, until: float | None = None) -> Decision | None:
        """Run the plant to the next decision epoch; None once the horizon is reached, or
        (with ``until``) once no decision comes before that time, the clock then at ``until``."""
        env = self.env
        step, next_decision = env.step, self._next_decision
        while True:
            if self.finished:
                return None
            decision = next_decision()
            if decision is not None:
                return decision
            if until is not None and env.peek() >= until:
                if env.now < until:
                    env.run(until=until)
                return None
            step()

    def advance(self, until: float, policy: Policy) -> None:
        """Run to time ``until`` (or the horizon), answering decisions with ``policy``."""
        while (d := self.run_until_decision(until)) is not None:
            self.answer(d, policy.act(d))

    @classmethod
    def from_state(
        cls,
        scenario: Scenario,
        *,
        t: float,
        robots: Iterable[RobotRecord],
        waiting: Iterable[Task],
        known: Iterable[Task] = (),
        next_task_id: int,
        seed: int | None = None,
        station: StationMap | None = None,
        estimates: Estimates | None = None,
        recorder: Recorder | None = None,
    ) -> Simulation:
        """A plant at time ``t`` holding ``robots``, the ``waiting`` tasks in queue order and the
        other ``known`` tasks (assigned or in service), not started: no processes, random
        streams, arrivals or faults, so it costs little for a large fleet. It answers queries
        and :meth:`build_decision` as a running plant in that state would (the fleet bus's
        decisions, :mod:`desim.fleet.decide`); to run on from a whole state, use
        :meth:`from_snapshot`. Every record is copied (``dataclasses.replace``, all fields),
        so the caller's stay its own; a twin (``physical=False``) on ``estimates``."""
        sim = cls(
            scenario,
            seed,
            physical=False,
            recorder=recorder if recorder is not None else Recorder(keep=False, digest=False),
            station=station,
            estimates=estimates,
            arrivals=False,
            faults=False,
            _restore_at=t,
        )
        # a record's runtime handles belong to its own plant's processes: never copied
        sim.robots.extend(
            dataclasses.replace(r, process=None, wake=None, dock_request=None) for r in robots
        )
        for task in waiting:
            copy = dataclasses.replace(task)
            sim.queue.push(copy)
            sim.tasks[copy.id] = copy
        for task in known:
            if task.id not in sim.tasks:
                sim.tasks[task.id] = dataclasses.replace(task)
        sim.next_task_id = next_task_id
        return sim

    # ------------------------------------------------------------------ snapshots
    def snapshot(self) -> Snapshot:
        """The whole running state now, as plain frozen data (see :mod:`desim.snapshot`)."""
        return take_snapshot(self)

    @classmethod
    def from_snapshot(
        cls,
        snapshot: Snapshot,
        scenario: Scenario,
        *,
        physical: bool | None = None,
        station: StationMap | None = None,
        recorder: Recorder | None = None,
        estimates: Estimates | None = None,
        arrivals: bool = True,
        faults: bool = True,
    ) -> Simulation:
        """A running plant rebuilt from ``snapshot`` with ``scenario``'s parameters.

        ``physical`` defaults to the snapshot's; a twin passes False (and its estimates).
        ``arrivals`` / ``faults`` off: the copy generates no new tasks / faults (a tracking
        twin learns of those from the plant). The new trace starts with ``run_start`` and one
        ``task_carried`` per open task."""
        sim = cls(
            scenario,
            snapshot.seed,
            physical=snapshot.physical if physical is None else physical,
            recorder=recorder,
            station=station,
            estimates=estimates,
            arrivals=arrivals,
            faults=faults,
            _restore_at=snapshot.t,
        )
        restore_into(sim, snapshot)
        sim._start_processes()
        sim._emit_run_start()
        for task in sorted(sim.tasks.values(), key=lambda t: t.id):
            sim.recorder.emit(
                TaskCarried(
                    snapshot.t,
                    task.id,
                    task.arrival_t,
                    task.priority,
                    task.emergent,
                    task.deadline_t,
                    task.start_t,
                    task.state.value,
                )
            )
        return sim

    def fork(
        self,
        *,
        recorder: Recorder | None = None,
        arrivals: bool | None = None,
        faults: bool | None = None,
    ) -> Simulation:
        """An independent copy that continues exactly like this plant would (arrivals and
        faults as in this plant unless told)."""
        return Simulation.from_snapshot(
            self.snapshot(),
            self.scenario,
            station=self.station,
            recorder=recorder,
            estimates=self.estimates,
            physical=self.physical,
            arrivals=self.arrivals_on if arrivals is None else arrivals,
            faults=self.faults_on if faults is None else faults,
        )

    # ------------------------------------------------------------------ counters
    def counters(self) -> Counters:
        """The running counters now (what a snapshot keeps beside records and queues)."""
        return Counters(
            self.next_task_id,
            self.next_routine_t,
            self.next_emergent_t,
            self.generated,
            self.completed,
            self.energy_wh,
            self._backlog_min,
            self._backlog_t,
            self.finished,
            self.decisions,
        )

    def restore_counters(self, counters: Counters) -> None:
        """Set the running counters (a plant being restored from a snapshot)."""
        self.next_task_id = counters.next_task_id
        self.next_routine_t = counters.next_routine_t
        self.next_emergent_t = counters.next_emergent_t
        self.generated = counters.generated
        self.completed = counters.completed
        self.energy_wh = counters.energy_wh
        self._backlog_min = counters.backlog_min
        self._backlog_t = counters.backlog_t
        self.finished = counters.finished
        self.decisions = counters.decisions

    # ------------------------------------------------------------------ queue values
    def _backlog_tick(self) -> None:
        """Integrate B = len(tasks) up to now; call right before B changes."""
        now = self.env.now
        self._backlog_min += len(self.tasks) * (now - self._backlog_t) / 60.0
        self._backlog_t = now

    def queue_state(self) -> QueueState:
        """theta(now) and the running totals of energy and backlog-minutes."""
        now = self.env.now
        backlog = len(self.tasks)
        return QueueState(
            now,
            self.queue.lengths(),
            backlog,
            self.deficit.value(now),
            self.energy_wh,
            self._backlog_min + backlog * (now - self._backlog_t) / 60.0,
        )

    def account_energy(self, wh: float) -> None:
        """Add ``wh`` to the plant's energy total and to the deficit D now."""
        self.energy_wh += wh
        self.deficit.add(self.env.now, wh)

    # ------------------------------------------------------------------ running whole
    def run(self, policy: Policy) -> Simulation:
        """Run to the horizon with ``policy`` (``reset`` is the caller's business)."""
        while (d := self.run_until_decision()) is not None:
            self.answer(d, policy.act(d))
        return self

    def metrics(self) -> RunMetrics:
        """Metrics of the run so far, from the kept trace (see :mod:`desim.metrics`)."""
        from desim.metrics import compute_metrics

        return compute_metrics(self.recorder.events, end_t=self.env.now)
