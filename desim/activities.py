"""Robot activities: travel, inspect, charge, fail, idle (MODEL.md section 5).

Each transition updates the robot's record and emits its trace records; the driver process in
:mod:`desim.sim` only waits for the end of the activity the record says. Positions and
batteries between transitions follow from the record (start values and rates).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, NamedTuple

from desim.records import RobotRecord, Status, Task, TaskState
from desim.trace import (
    Assigned,
    ChargeEnd,
    ChargeStart,
    Fault,
    IdleEnd,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Preempted,
    Repaired,
    Requeued,
)
from planning import Cell

if TYPE_CHECKING:
    from desim.sim import Simulation

__all__ = ["Activities", "RobotFree"]


class RobotFree(NamedTuple):
    """When, where and with what battery a robot will next be free (fleet manager's estimates).

    ``t`` absolute time (s) and ``in_s`` the same from now; ``cell`` where it will stand;
    ``battery_wh`` its battery then; ``point`` / ``dock``: the inspection point or dock it will
    be free at (both None: where it stands now)."""

    t: float
    cell: Cell
    battery_wh: float
    in_s: float
    point: int | None = None
    dock: int | None = None


class Activities:
    """Mixin of :class:`desim.sim.Simulation` holding the robot transitions."""

    # ------------------------------------------------------------------ where a robot is
    def leg_progress_m(self: Simulation, r: RobotRecord, t: float | None = None) -> float:
        """Metres travelled on the current leg at time ``t`` (default now)."""
        t = self.env.now if t is None else t
        return min(r.leg_speed_mps * (t - r.since_t), r.leg_stop_m)

    def position_now(self: Simulation, r: RobotRecord) -> tuple[float, float]:
        """Where robot ``r`` is now (world x, y in m), along its leg if it travels."""
        if r.status in (Status.TRAVELLING, Status.TO_DOCK) and r.path is not None:
            return r.path.position_at(self.leg_progress_m(r))
        return (r.x, r.y)

    def position_cell(self: Simulation, r: RobotRecord) -> Cell:
        """The grid cell under the robot now."""
        x, y = self.position_now(r)
        return self.station.grid.cell_at_xy(x, y)

    def battery_now(self: Simulation, r: RobotRecord) -> float:
        """Battery (Wh) at the current instant, from the record's start value and rate."""
        dt = self.env.now - r.since_t
        st = r.status
        if st in (Status.TRAVELLING, Status.TO_DOCK):
            return max(r.battery_wh - r.leg_wh_per_m * self.leg_progress_m(r), 0.0)
        if st is Status.IDLE or st is Status.QUEUED:
            return max(r.battery_wh - self.scenario.robots.idle_w * dt / 3600.0, 0.0)
        if st is Status.CHARGING:
            cap = self.scenario.robots.battery_wh
            return min(r.battery_wh + self.scenario.robots.charge_w * dt / 3600.0, cap)
        if st is Status.INSPECTING:
            done = dt / max(r.service_end_t - r.since_t, 1e-12)
            return max(r.battery_wh - r.service_wh * min(done, 1.0), 0.0)
        return r.battery_wh

    def robot_free_at(self: Simulation, r: RobotRecord) -> RobotFree:
        """When, where and with what battery robot ``r`` will next be free, from the fleet
        manager's estimates: idle: here, now, its battery now; travelling to or inspecting a
        task: that task's point, at the estimated end of its service, with the energy of the
        rest of the leg and of the service spent; going to a dock, queued or charging: its
        dock, at the end of a full charge (the wait for a busy charger is not predicted),
        battery full; failed: where it stopped, at the end of the repair (battery swapped if
        it ran empty)."""
        now = self.env.now
        est = self.estimates
        spec = self.scenario.robots
        cap = spec.battery_wh
        st = r.status
        b_now = self.battery_now(r)
        if st is Status.IDLE:
            return RobotFree(now, self.position_cell(r), b_now, 0.0)
        if st in (Status.TRAVELLING, Status.INSPECTING) and r.task is not None:
            task = self.tasks[r.task]
            if st is Status.TRAVELLING:
                rest_m = max(r.leg_stop_m - self.leg_progress_m(r), 0.0)
                free = max(r.leg_end_t - now, 0.0) + est.service_s(task)
                service_wh = task.inspect_wh * task.remaining_s / task.service_s
                battery = b_now - est.move_wh_per_m * rest_m - service_wh
            else:
                span = max(r.service_end_t - r.since_t, 1e-12)
                done = min(max((now - r.since_t) / span, 0.0), 1.0)
                free = max(r.service_end_t - now, 0.0)
                battery = b_now - r.service_wh * (1.0 - done)
            cell = self.station.points[task.point].cell
            return RobotFree(now + free, cell, battery, free, point=task.point)
        if st in (Status.TO_DOCK, Status.QUEUED, Status.CHARGING) and r.dock is not None:
            if st is Status.CHARGING:
                free = max(r.charge_end_t - now, 0.0)
            else:
                moving = st is Status.TO_DOCK
                rest_m = max(r.leg_stop_m - self.leg_progress_m(r), 0.0) if moving else 0.0
                arrive_s = max(r.leg_end_t - now, 0.0) if moving else 0.0
                b_arrive = max(b_now - est.move_wh_per_m * rest_m, 0.0)
                free = arrive_s + (cap - b_arrive) * (3600.0 / spec.charge_w)
            cell = self.station.docks[r.dock]
            return RobotFree(now + free, cell, cap, free, dock=r.dock)
        # failed (or a state without a target): where it is, after the repair
        free = max(r.repair_end_t - now, 0.0) if math.isfinite(r.repair_end_t) else 0.0
        battery = cap if r.fault_cause == "battery_empty" else b_now
        return RobotFree(now + free, self.position_cell(r), battery, free)

    def distance_to(self: Simulation, r: RobotRecord, goal: Cell) -> float:
        """Path distance (m) from the robot's current place to a point or dock cell."""
        anchor, extra = self._anchor(r, goal)
        return extra + self.station.distances.value(goal, anchor)

    def _anchor(self: Simulation, r: RobotRecord, goal: Cell) -> tuple[Cell, float]:
        """The path cell to start from (last or next) and the straight metres to reach it."""
        x, y = self.position_now(r)
        grid = self.station.grid
        if r.next_cell is None:  # one option: no distance to compare (the caller reads it)
            cx, cy = grid.cell_center_xy(r.cell)
            return r.cell, math.hypot(x - cx, y - cy)
        value = self.station.distances.value
        best: tuple[float, Cell, float] | None = None
        for cell in (r.cell, r.next_cell):
            cx, cy = grid.cell_center_xy(cell)
            extra = math.hypot(x - cx, y - cy)
            total = extra + value(goal, cell)
            if best is None or total < best[0]:
                best = (total, cell, extra)
        assert best is not None
        return best[1], best[2]

    # ------------------------------------------------------------------ idle
    def _close_idle(self: Simulation, r: RobotRecord, now: float) -> None:
        battery = self.battery_now(r)
        used = r.battery_wh - battery
        if now > r.since_t:
            self.account_energy(used)
            self.recorder.emit(IdleEnd(now, r.id, r.since_t, used))
        r.battery_wh = battery
        r.since_t = now

    def _leave_idle(self: Simulation, r: RobotRecord) -> None:
        self._close_idle(r, self.env.now)

    def _become_idle(self: Simulation, r: RobotRecord) -> None:
        r.status = Status.IDLE
        self.maybe_idle = True  # the next decision check scans the robots again
        r.task = None
        r.since_t = self.env.now
        r.hold_until_t = self.env.now
        sc = self.scenario.robots
        if not self.queue and r.battery_wh < sc.auto_charge_frac * sc.battery_wh:
            self._go_charge(r)

    def _kick(self: Simulation, r: RobotRecord) -> None:
        """Make the driver re-read the record (wake it if idle, else interrupt its wait)."""
        if r.wake is not None and not r.wake.triggered:
            r.wake.succeed()
        else:
            r.process.interrupt("record changed")

    # ------------------------------------------------------------------ travel
    def _start_leg(
        self: Simulation,
        r: RobotRecord,
        goal: Cell,
        status: Status,
        anchored: tuple[Cell, float] | None = None,
    ) -> None:
        """Start a leg to ``goal``; ``anchored``: :meth:`_anchor` of it, if the caller has it."""
        now = self.env.now
        anchor, extra = self._anchor(r, goal) if anchored is None else anchored
        path = self.station.distances.path(anchor, goal)
        assert path is not None, "reachability is checked when the station is built"
        cells = path.cells
        if extra > 1e-9:
            # the robot stands on the straight segment between r.cell and r.next_cell; the
            # prepended waypoint gets the end of that segment it is not heading for
            other = r.next_cell if anchor == r.cell and r.next_cell is not None else r.cell
            path = path.prepend(self.position_now(r))
            cells = (other, *cells)
        if self.physical:
            noise = self.scenario.noise
            # normal(0.0, 1.0, size=2): the same two draws as floats (test_hot_path.py)
            gen = self.rng["noise"]
            eps_v = gen.standard_normal()
            eps_e = gen.standard_normal()
            speed = (
                self.scenario.robots.speed_mps
                * (1 + noise.speed_bias)
                * max(0.2, 1 + noise.speed_noise * eps_v)
            )
            wh_m = (
                self.scenario.robots.move_wh_per_m
                * (1 + noise.energy_bias)
                * max(0.2, 1 + noise.energy_noise * eps_e)
            )
        else:
            speed, wh_m = self.estimates.speed_mps, self.estimates.move_wh_per_m
        # a list first: tuple(<generator>) leaves odd-sized tuples on CPython's free lists
        waypoints = tuple(list(map(tuple, path.simplified_waypoints().tolist())))
        r.x, r.y = waypoints[0]  # path.start: a simplified path keeps its first waypoint
        r.status = status
        r.since_t = now
        r.path = path
        r.path_cells = cells
        r.next_cell = None
        r.leg_speed_mps = float(speed)
        r.leg_wh_per_m = float(wh_m)
        reach = r.battery_wh / r.leg_wh_per_m if r.leg_wh_per_m > 0 else math.inf
        r.leg_stop_m = min(path.length_m, reach)
        r.leg_end_t = now + r.leg_stop_m / r.leg_speed_mps
        purpose = "task" if status is Status.TRAVELLING else "dock"
        self.recorder.emit(
            LegStart(
                now, r.id, r.task, purpose, path.length_m, r.leg_speed_mps, r.leg_end_t, waypoints
            )
        )

    def _stop_leg(self: Simulation, r: RobotRecord, interrupted: bool) -> None:
        """End the current leg now (arrived, or stopped part way); account distance and energy."""
        s = self.leg_progress_m(r)
        path = r.path
        assert path is not None
        r.x, r.y = path.position_at(s)
        i = path.segment_index_at(s)
        if s >= path.length_m - 1e-9:
            r.cell, r.next_cell = r.path_cells[-1], None
        elif s <= path.cumulative[i] + 1e-9:
            r.cell, r.next_cell = r.path_cells[i], None
        else:  # part way along segment i: between two adjacent path cells
            r.cell, r.next_cell = r.path_cells[i], r.path_cells[i + 1]
        energy = r.leg_wh_per_m * s
        r.battery_wh = max(r.battery_wh - energy, 0.0)
        r.distance_m += s
        self.account_energy(energy)
        self.recorder.emit(LegEnd(self.env.now, r.id, r.task, r.x, r.y, s, energy, interrupted))
        r.path = None
        r.path_cells = ()
        r.since_t = self.env.now

    def _finish_leg(self: Simulation, r: RobotRecord) -> None:
        empty = r.leg_stop_m < r.path.length_m - 1e-9  # type: ignore[union-attr]
        going_to = r.status
        self._stop_leg(r, interrupted=empty)
        if empty:
            self._fail(r, "battery_empty", already_stopped=True)
        elif going_to is Status.TRAVELLING:
            self._start_inspection(r)
        else:
            self._queue_at_dock(r)

    # ------------------------------------------------------------------ tasks
    def _assign(self: Simulation, r: RobotRecord, task: Task) -> None:
        self.queue.remove(task)
        task.state = TaskState.ASSIGNED
        task.robot = r.id
        r.task = task.id
        goal = self.station.points[task.point].cell
        anchored = self._anchor(r, goal)  # distance_to's, kept for the leg
        distance = anchored[1] + self.station.distances.value(goal, anchored[0])
        self.recorder.emit(Assigned(self.env.now, r.id, task.id, distance))
        self._start_leg(r, goal, Status.TRAVELLING, anchored)

    def _start_inspection(self: Simulation, r: RobotRecord) -> None:
        now = self.env.now
        task = self.tasks[r.task]  # type: ignore[index]
        if self.physical:
            eps = self.rng["noise"].standard_normal()  # normal(): the same draw
            factor = max(0.2, 1 + self.scenario.noise.service_noise * eps)
        else:
            factor = self.estimates.service_factor.get(task.kind, 1.0)
        task.state = TaskState.IN_SERVICE
        if task.start_t is None:
            task.start_t = now
        r.status = Status.INSPECTING
        r.since_t = now
        r.service_factor = factor
        r.service_wh = task.inspect_wh * task.remaining_s / task.service_s
        r.service_end_t = now + task.remaining_s * factor
        self.recorder.emit(
            InspectStart(now, r.id, task.id, task.remaining_s * factor, task.remaining_s)
        )

    def _stop_inspection(self: Simulation, r: RobotRecord, completed: bool) -> Task:
        now = self.env.now
        task = self.tasks[r.task]  # type: ignore[index]
        total = r.service_end_t - r.since_t
        frac = 1.0 if completed or total <= 0 else min((now - r.since_t) / total, 1.0)
        energy = r.service_wh * frac
        r.battery_wh = max(r.battery_wh - energy, 0.0)
        self.account_energy(energy)
        task.remaining_s = 0.0 if completed else task.remaining_s * (1.0 - frac)
        self.recorder.emit(InspectEnd(now, r.id, task.id, energy, completed))
        r.since_t = now
        return task

    def _finish_inspection(self: Simulation, r: RobotRecord) -> None:
        task = self._stop_inspection(r, completed=True)
        task.state = TaskState.DONE
        self._backlog_tick()
        del self.tasks[task.id]
        self.completed += 1
        if r.battery_wh <= 0.0:
            self._fail(r, "battery_empty", already_stopped=True)
        else:
            self._become_idle(r)

    def _requeue(self: Simulation, task: Task, reason: str) -> None:
        task.state = TaskState.WAITING
        task.robot = None
        self.queue.push(task)
        self.recorder.emit(Requeued(self.env.now, task.id, reason, task.remaining_s))
        now = self.env.now
        for o in self.robots:  # a task back in Q ends every "wait"
            if o.hold_until_t > now:
                o.hold_until_t = now

    def _interrupt_task(self: Simulation, r: RobotRecord) -> Task | None:
        """Stop the task work of ``r`` part way; the task is left ready to requeue."""
        if r.status is Status.TRAVELLING:
            self._stop_leg(r, interrupted=True)
        elif r.status is Status.INSPECTING:
            self._stop_inspection(r, completed=False)
        else:
            return None
        task = self.tasks[r.task]  # type: ignore[index]
        r.task = None
        return task

    def _preempt(self: Simulation, r: RobotRecord, alarm: Task) -> None:
        old = self._interrupt_task(r)
        assert old is not None
        self.recorder.emit(Preempted(self.env.now, r.id, old.id, alarm.id, old.remaining_s))
        self._requeue(old, "preempted")
        self._assign(r, alarm)

    # ------------------------------------------------------------------ docks
    def _choose_dock(self: Simulation, r: RobotRecord) -> int:
        claims = [0] * len(self.station.docks)
        for o in self.robots:
            if o.dock is not None:
                claims[o.dock] += 1
        # the order is (claimed, claims, distance, index): distances only for the docks with
        # the fewest claims, the same choice as ranking every dock by all four
        fewest = min(claims)
        docks = self.station.docks
        return min(
            (i for i in range(len(docks)) if claims[i] == fewest),
            key=lambda i: (self.distance_to(r, docks[i]), i),
        )

    def _go_charge(self: Simulation, r: RobotRecord) -> None:
        r.task = None
        r.dock = self._choose_dock(r)
        self._start_leg(r, self.station.docks[r.dock], Status.TO_DOCK)

    def _queue_at_dock(self: Simulation, r: RobotRecord) -> None:
        r.status = Status.QUEUED
        r.since_t = self.env.now
        r.dock_request = self.docks[r.dock].request()  # type: ignore[index]

    def _start_charge(self: Simulation, r: RobotRecord) -> None:
        now = self.env.now
        self._close_idle(r, now)  # waiting in the dock queue draws idle power
        cap = self.scenario.robots.battery_wh
        r.status = Status.CHARGING
        r.since_t = now
        r.charge_end_t = now + (cap - r.battery_wh) / self.scenario.robots.charge_w * 3600.0
        self.recorder.emit(ChargeStart(now, r.id, r.dock, r.battery_wh))  # type: ignore[arg-type]

    def _stop_charge(self: Simulation, r: RobotRecord, interrupted: bool) -> None:
        now = self.env.now
        battery = self.battery_now(r) if interrupted else self.scenario.robots.battery_wh
        self.recorder.emit(
            ChargeEnd(now, r.id, r.dock, battery, battery - r.battery_wh, interrupted)  # type: ignore[arg-type]
        )
        r.battery_wh = battery
        r.since_t = now
        self.docks[r.dock].release(r.dock_request)  # type: ignore[index]
        r.dock, r.dock_request = None, None
        r.charge_end_t = math.inf

    def _finish_charge(self: Simulation, r: RobotRecord) -> None:
        self._stop_charge(r, interrupted=False)
        self._become_idle(r)

    # ------------------------------------------------------------------ faults
    def _fail(self: Simulation, r: RobotRecord, cause: str, already_stopped: bool = False) -> None:
        """Robot ``r`` stops where it is; its task goes back to Q; repair takes faults.repair_s."""
        now = self.env.now
        task: Task | None = None
        st = r.status
        if not already_stopped:
            if st in (Status.TRAVELLING, Status.INSPECTING):
                task = self._interrupt_task(r)
            elif st is Status.TO_DOCK:
                self._stop_leg(r, interrupted=True)
            elif st is Status.IDLE:
                self._close_idle(r, now)
            elif st is Status.QUEUED:
                self._close_idle(r, now)
                r.dock_request.cancel()
            elif st is Status.CHARGING:
                self._stop_charge(r, interrupted=True)
        elif r.task is not None:
            task = self.tasks.get(r.task)
        if st in (Status.TO_DOCK, Status.QUEUED):
            r.dock, r.dock_request = None, None
        r.status = Status.FAILED
        r.task = None
        r.since_t = now
        r.fault_cause = cause
        r.repair_end_t = now + self.scenario.faults.repair_s
        self.recorder.emit(Fault(now, r.id, cause, task.id if task else None, r.repair_end_t))
        if task is not None and task.state is not TaskState.DONE:
            self._requeue(task, cause)
        if not already_stopped:
            self._kick(r)

    def _finish_repair(self: Simulation, r: RobotRecord) -> None:
        if r.fault_cause == "battery_empty":
            r.battery_wh = self.scenario.robots.battery_wh  # swapped during the recovery
        r.repair_end_t = math.inf
        r.fault_cause = ""
        self.recorder.emit(Repaired(self.env.now, r.id))
        self._become_idle(r)
