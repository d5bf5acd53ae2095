"""What to draw at time t: plain frozen data computed from a live plant (and its twin) or from a
trace, with no viser in sight (docs/ARCHITECTURE.md habit 13). :mod:`web_viewer.scene` applies a
:class:`Frame` to the browser; tests compare frames directly.

Positions are the plant's metres (``x`` east, ``y`` south, as :mod:`desim` has them); a robot
on a leg is placed by arc length along its path (speed times time since the leg started,
capped where its battery would run out), and its remaining path is the rest of the polyline.
A frame at time t shows the state *before* the records stamped exactly t, which is what a live
plant stopped at t (``run_until_decision(until=t)``) holds.

The same frame comes out of :func:`live_frame` on a plant run to t and out of
:meth:`TraceTimeline.frame_at` (:mod:`web_viewer.timeline`) on that plant's trace file, up to
the trace's rounding (milliseconds for times, 1e-6 for other numbers). The twin's belief is not
in a trace, so a replayed frame has no ghosts.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

from desim.metrics import RunMetrics
from desim.records import Status, TaskState
from desim.view import PlantView
from planning import Path

__all__ = [
    "OKABE_ITO",
    "ROBOT_COLORS",
    "alarm_pulse",
    "Frame",
    "GhostFrame",
    "MetricsView",
    "PathCache",
    "RobotFrame",
    "TaskFrame",
    "battery_color",
    "ghosts_beyond",
    "live_frame",
    "marker_scale",
    "metrics_view",
    "nearest_point",
    "ray_to_ground",
    "remaining_path",
    "stack_slots",
    "task_color",
]

RGB = tuple[int, int, int]

#: Okabe and Ito's colour-blind-safe palette ("Color Universal Design", 2008): eight colours
#: that stay apart under protanopia, deuteranopia and tritanopia
#: (tests/web_viewer/test_palette.py checks them on simulated colour-vision deficiency).
OKABE_ITO: dict[str, RGB] = {
    "black": (0, 0, 0),
    "orange": (230, 159, 0),
    "sky blue": (86, 180, 233),
    "bluish green": (0, 158, 115),
    "yellow": (240, 228, 66),
    "blue": (0, 114, 178),
    "vermillion": (213, 94, 0),
    "reddish purple": (204, 121, 167),
}
#: A robot's status colour: one Okabe-Ito colour each (reddish purple is left to the tasks).
ROBOT_COLORS: dict[str, RGB] = {
    Status.IDLE.value: OKABE_ITO["black"],
    Status.TRAVELLING.value: OKABE_ITO["blue"],
    Status.INSPECTING.value: OKABE_ITO["bluish green"],
    Status.TO_DOCK.value: OKABE_ITO["yellow"],
    Status.QUEUED.value: OKABE_ITO["orange"],
    Status.CHARGING.value: OKABE_ITO["sky blue"],
    Status.FAILED.value: OKABE_ITO["vermillion"],
}
# Task markers, apart from every robot colour: routine priorities from white (lowest) to
# reddish purple (highest below the alarms), alarms a bright crimson, late tasks deep violet.
ALARM_COLOR: RGB = (255, 20, 60)
LATE_COLOR: RGB = (110, 0, 150)
_ROUTINE_LOW: RGB = (255, 255, 255)  # lowest routine priority
_ROUTINE_HIGH: RGB = OKABE_ITO["reddish purple"]  # highest routine priority below the alarms
_MOVING = (Status.TRAVELLING, Status.TO_DOCK)
_STATE_VALUE = {s: s.value for s in TaskState}  # Enum.value is a slow descriptor


@dataclass(frozen=True, slots=True)
class RobotFrame:
    """One robot: plant position (m), heading (rad, None when standing), status value,
    battery fraction, task id, the rest of its path from here (empty when standing), and
    ``eta_t``: when it will next be free (s, the fleet manager's estimate; None: unknown)."""

    id: int
    x: float
    y: float
    heading: float | None
    status: str
    battery_frac: float
    task: int | None
    path: tuple[tuple[float, float], ...] = ()
    eta_t: float | None = None


@dataclass(frozen=True, slots=True)
class TaskFrame:
    """An open task at inspection point ``point`` (plant position ``x, y``): ``state`` is
    waiting / assigned / in_service; ``late`` once past its deadline; ``slot`` its place in the
    stack of open tasks at the same point (0 at the bottom, by task id); ``arrival_t`` and
    ``deadline_t`` (s, None: no deadline) its arrival and deadline."""

    id: int
    point: int
    x: float
    y: float
    priority: int
    emergent: bool
    state: str
    late: bool
    robot: int | None
    slot: int = 0
    arrival_t: float = 0.0
    deadline_t: float | None = None


@dataclass(frozen=True, slots=True)
class GhostFrame:
    """Where the twin believes robot ``robot`` is, ``error_m`` away from the real one."""

    robot: int
    x: float
    y: float
    heading: float | None
    error_m: float


@dataclass(frozen=True, slots=True)
class MetricsView:
    """The panel's figures at time ``t`` (s): headline metrics so far and theta(t)."""

    t: float
    completion_pct: float
    mean_wait_min: float
    energy_wh: float
    cost: float
    queue: tuple[int, ...]  # Q_1..Q_K waiting now
    backlog: int  # B: tasks in the system now
    deficit_wh: float  # D now
    generated: int
    completed: int
    emergent_on_time_pct: float


@dataclass(frozen=True)
class Frame:
    """Everything that moves, at simulated time ``t`` (s)."""

    t: float
    robots: tuple[RobotFrame, ...]
    tasks: tuple[TaskFrame, ...]
    ghosts: tuple[GhostFrame, ...] = ()
    metrics: MetricsView | None = None
    finished: bool = False


# ---------------------------------------------------------------------- colours and sizes
def _mix(a: RGB, b: RGB, w: float) -> RGB:
    return tuple(int(round(x + (y - x) * w)) for x, y in zip(a, b, strict=True))  # type: ignore[return-value]


def task_color(task: TaskFrame, levels: int) -> RGB:
    """A task marker's colour: by priority (routine levels from white to reddish purple, alarms
    crimson),
    darker once assigned, darker still in service; late tasks are violet whatever their state."""
    return _task_color(task.priority, task.emergent, task.state, task.late, levels)


@functools.lru_cache(maxsize=256)
def _task_color(priority: int, emergent: bool, state: str, late: bool, levels: int) -> RGB:
    if late:
        return LATE_COLOR
    if emergent:
        base = ALARM_COLOR
    else:
        routine_levels = max(levels - 1, 1)
        w = (priority - 1) / (routine_levels - 1) if routine_levels > 1 else 0.0
        base = _mix(_ROUTINE_LOW, _ROUTINE_HIGH, min(max(w, 0.0), 1.0))
    if state == TaskState.ASSIGNED.value:
        return _mix(base, (0, 0, 0), 0.25)
    if state == TaskState.IN_SERVICE.value:
        return _mix(base, (0, 0, 0), 0.5)
    return base


_STATE_SCALE = {TaskState.ASSIGNED.value: 0.85, TaskState.IN_SERVICE.value: 0.7}


def alarm_pulse(phase_s: float) -> float:
    """The pulsing factor of alarm markers at wall time ``phase_s`` (period 0.8 s)."""
    return 1.2 + 0.4 * math.sin(2.0 * math.pi * phase_s / 0.8)


def marker_scale(task: TaskFrame, phase_s: float, pulse: float | None = None) -> float:
    """Size factor of a task marker: waiting 1, assigned 0.85, in service 0.7; an alarm
    pulses (period 0.8 s of wall time ``phase_s``) between 0.8 and 1.6 of that. ``pulse``:
    :func:`alarm_pulse` of ``phase_s`` if already known."""
    base = _STATE_SCALE.get(task.state, 1.0)
    if task.emergent:
        base *= alarm_pulse(phase_s) if pulse is None else pulse
    return base


def battery_color(frac: float) -> RGB:
    """Red when empty, amber at half, green when full."""
    f = min(max(frac, 0.0), 1.0)
    if f < 0.5:
        return _mix((220, 40, 30), (240, 190, 30), f / 0.5)
    return _mix((240, 190, 30), (40, 190, 70), (f - 0.5) / 0.5)


# ---------------------------------------------------------------------- paths and stacking
def remaining_path(path: Path, s: float) -> tuple[tuple[float, float], ...]:
    """The rest of polyline ``path`` from arc length ``s``: the position there, then every
    later waypoint."""
    x, y = path.position_at(s)
    out = [(x, y)]
    for (wx, wy), c in zip(path.waypoints.tolist(), path.cumulative.tolist(), strict=True):
        if c > s + 1e-9:
            out.append((wx, wy))
    return tuple(out) if len(out) > 1 else ()


def stack_slots(tasks: list[TaskFrame]) -> tuple[TaskFrame, ...]:
    """``tasks`` (sorted by id) with ``slot`` set: the number of earlier tasks at the same point."""
    seen: dict[int, int] = {}
    out = []
    for task in tasks:
        n = seen.get(task.point, 0)
        seen[task.point] = n + 1
        out.append(task if task.slot == n else _with_slot(task, n))
    return tuple(out)


def _with_slot(task: TaskFrame, slot: int) -> TaskFrame:
    return TaskFrame(
        task.id,
        task.point,
        task.x,
        task.y,
        task.priority,
        task.emergent,
        task.state,
        task.late,
        task.robot,
        slot,
        task.arrival_t,
        task.deadline_t,
    )


def ghosts_beyond(
    robots: tuple[RobotFrame, ...], believed: tuple[RobotFrame, ...], threshold_m: float
) -> tuple[GhostFrame, ...]:
    """A ghost for each robot whose believed position is more than ``threshold_m`` metres from
    its real one (matched by robot id)."""
    real = {r.id: r for r in robots}
    out = []
    for b in believed:
        r = real.get(b.id)
        if r is None:
            continue
        err = math.hypot(b.x - r.x, b.y - r.y)
        if err > threshold_m:
            out.append(GhostFrame(b.id, b.x, b.y, b.heading, err))
    return tuple(out)


# ---------------------------------------------------------------------- live
class PathCache:
    """Simplified copies of the robots' current paths (a leg's path is simplified once,
    not at every frame)."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[Path, Path]] = {}

    def simplified(self, robot: int, path: Path) -> Path:
        """``path`` simplified for drawing, computed once per path of ``robot``."""
        hit = self._cache.get(robot)
        if hit is not None and hit[0] is path:
            return hit[1]
        simple = path.simplified()
        self._cache[robot] = (path, simple)
        return simple


def robot_frames(
    sim: PlantView, paths: PathCache | None = None, eta: bool = False
) -> tuple[RobotFrame, ...]:
    """The robots of a running plant (or twin) at its current time; with ``eta``, when each
    will next be free (:meth:`desim.sim.Simulation.robot_free_at`)."""
    cap = sim.scenario.robots.battery_wh
    out = []
    for r in sim.robots:
        x, y = sim.position_now(r)
        heading: float | None = None
        rest: tuple[tuple[float, float], ...] = ()
        if r.status in _MOVING and r.path is not None:
            s = sim.leg_progress_m(r)
            path = paths.simplified(r.id, r.path) if paths is not None else r.path.simplified()
            heading = path.heading_at(s)
            rest = remaining_path(path, s)
        eta_t = sim.robot_free_at(r).t if eta else None
        out.append(
            RobotFrame(
                r.id, x, y, heading, r.status.value, sim.battery_now(r) / cap, r.task, rest, eta_t
            )
        )
    return tuple(out)


def task_frames(sim: PlantView) -> tuple[TaskFrame, ...]:
    """The open tasks of a running plant, by id, stacked per point."""
    now = sim.now
    grid = sim.station.grid
    points = sim.station.points
    stacked: dict[int, int] = {}
    out = []
    for tid in sorted(sim.tasks):
        t = sim.tasks[tid]
        x, y = grid.cell_center_xy(points[t.point].cell)
        late = t.deadline_t is not None and now > t.deadline_t
        slot = stacked.get(t.point, 0)
        stacked[t.point] = slot + 1
        state = _STATE_VALUE[t.state]
        out.append(
            TaskFrame(
                tid, t.point, x, y, t.priority, t.emergent, state, late, t.robot, slot,
                t.arrival_t, t.deadline_t,
            )
        )  # fmt: skip
    return tuple(out)


def live_frame(
    plant: PlantView,
    twin: PlantView | None = None,
    ghost_threshold_m: float = 0.5,
    metrics: RunMetrics | None = None,
    paths: PathCache | None = None,
) -> Frame:
    """The frame of ``plant`` now. ``twin``: the twin's simulation, already brought to the
    plant's time, drawn as ghosts where it is more than ``ghost_threshold_m`` off. ``metrics``:
    the metrics of the run so far (:class:`desim.metrics.MetricsFold`) for the panel."""
    robots = robot_frames(plant, paths, eta=True)
    ghosts: tuple[GhostFrame, ...] = ()
    if twin is not None:
        ghosts = ghosts_beyond(robots, robot_frames(twin), ghost_threshold_m)
    view = None
    if metrics is not None:
        deficit = plant.deficit_now()  # D read without closing the plant's slots
        view = metrics_view(metrics, plant.now, plant.queue.lengths(), len(plant.tasks), deficit)
    return Frame(plant.now, robots, task_frames(plant), ghosts, view, plant.finished)


def metrics_view(
    metrics: RunMetrics, t: float, queue: tuple[int, ...], backlog: int, deficit_wh: float
) -> MetricsView:
    """The panel's figures at ``t`` from the metrics so far (:mod:`desim.metrics`) and
    theta(t) = (Q, B, D)."""
    # a rate over no finished task, a mean over no started one is undefined (NaN: a gap in
    # the plots, "n/a" in the tables), not the 100 % or 0 the metrics give for an empty base
    finished = metrics.completed + metrics.dropped
    started = metrics.generated - metrics.never_started
    nan = math.nan
    return MetricsView(
        t=float(t),
        completion_pct=float(metrics.completion_pct) if finished else nan,
        mean_wait_min=float(metrics.mean_wait_min) if started else nan,
        energy_wh=float(metrics.energy_wh),
        cost=float(metrics.cost),
        queue=tuple(int(q) for q in queue),
        backlog=int(backlog),
        deficit_wh=float(deficit_wh),
        generated=int(metrics.generated),
        completed=int(metrics.completed),
        emergent_on_time_pct=float(metrics.emergent_on_time_pct) if metrics.emergent else nan,
    )


# ---------------------------------------------------------------------- picking
def ray_to_ground(
    origin: tuple[float, float, float], direction: tuple[float, float, float]
) -> tuple[float, float] | None:
    """Where a click ray meets the ground plane z = 0 (world X, Y), or None if it does not."""
    oz, dz = origin[2], direction[2]
    if abs(dz) < 1e-12:
        return None
    s = -oz / dz
    if s < 0:
        return None
    return (origin[0] + s * direction[0], origin[1] + s * direction[1])


def nearest_point(
    points: tuple[tuple[float, float], ...] | list[tuple[float, float]],
    x: float,
    y: float,
    max_m: float = 4.0,
) -> int | None:
    """Index of the point nearest to ``(x, y)`` within ``max_m`` metres (ties: lowest index)."""
    best: tuple[float, int] | None = None
    for i, (px, py) in enumerate(points):
        d = math.hypot(px - x, py - y)
        if d <= max_m and (best is None or d < best[0]):
            best = (d, i)
    return None if best is None else best[1]
