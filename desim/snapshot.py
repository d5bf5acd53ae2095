"""Snapshots: the plant's whole running state as plain frozen data (MODEL.md section 9).

``Simulation.snapshot()`` makes one at the current instant; ``Simulation.from_snapshot``
rebuilds a running plant from it: robots mid-leg, mid-inspection, mid-charge, queued at a dock
or failed continue from their records (a leg half done keeps its absolute end time, a charge
continues from the recorded battery), the queues keep their contents and order, and every RNG
stream resumes from its saved state. Round trip: snapshot, rebuild, snapshot again gives equal
data, and both copies continue with identical traces.

A snapshot is plain data: :func:`to_dict` / :func:`from_dict` give a JSON-ready dictionary
without loss (floats round-trip exactly through ``json``).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import TYPE_CHECKING, Any

from desim.errors import SnapshotError
from desim.records import Counters, RobotRecord, Status, Task, TaskState
from planning import Cell, Path

if TYPE_CHECKING:
    from desim.sim import Simulation

__all__ = ["RobotSnapshot", "Snapshot", "TaskSnapshot", "from_dict", "to_dict"]

_RUNTIME = {"process", "wake", "dock_request", "path", "path_cells", "status", "cell", "next_cell"}
_ROBOT_SCALARS = tuple(f.name for f in fields(RobotRecord) if f.name not in _RUNTIME)


@dataclass(frozen=True)
class RobotSnapshot:
    """A robot record as data. ``x_now, y_now, battery_now_wh``: the values at the snapshot
    instant (the record's own ``x, y, battery_wh`` hold at ``since_t``)."""

    status: str
    cell: tuple[int, int]
    next_cell: tuple[int, int] | None
    path_waypoints: tuple[tuple[float, float], ...] | None
    path_cells: tuple[tuple[int, int], ...]
    record: tuple[tuple[str, Any], ...]
    x_now: float
    y_now: float
    battery_now_wh: float

    def value(self, name: str) -> Any:
        """One field of the saved robot record by name."""
        return dict(self.record)[name]


@dataclass(frozen=True)
class TaskSnapshot:
    id: int
    point: int
    kind: str
    priority: int
    arrival_t: float
    service_s: float
    inspect_wh: float
    deadline_t: float | None
    emergent: bool
    remaining_s: float
    state: str
    robot: int | None
    start_t: float | None


@dataclass(frozen=True)
class Snapshot:
    """The whole state of a running plant at time ``t`` (s)."""

    t: float
    scenario: str
    seed: int
    physical: bool
    robots: tuple[RobotSnapshot, ...]
    tasks: tuple[TaskSnapshot, ...]
    waiting: tuple[tuple[int, ...], ...]  # task ids of Q_1..Q_K in FIFO order
    dock_queues: tuple[tuple[int, ...], ...]  # per dock: charging robot first, then the queue
    counters: tuple[tuple[str, Any], ...]
    deficit: tuple[float, int, float]
    rng: tuple[tuple[str, Any], ...]
    fault_rng: tuple[Any, ...]
    preempt_requests: tuple[tuple[int, int], ...]

    def counter(self, name: str) -> Any:
        """One of the plant's saved counters by name."""
        return dict(self.counters)[name]


def _robot_snapshot(sim: Simulation, r: RobotRecord) -> RobotSnapshot:
    x, y = sim.position_now(r)
    return RobotSnapshot(
        status=r.status.value,
        cell=(r.cell[0], r.cell[1]),
        next_cell=(r.next_cell[0], r.next_cell[1]) if r.next_cell is not None else None,
        path_waypoints=(
            tuple((float(a), float(b)) for a, b in r.path.waypoints) if r.path is not None else None
        ),
        path_cells=tuple((c[0], c[1]) for c in r.path_cells),
        record=tuple((name, getattr(r, name)) for name in _ROBOT_SCALARS),
        x_now=float(x),
        y_now=float(y),
        battery_now_wh=float(sim.battery_now(r)),
    )


def _dock_queue(sim: Simulation, dock: int) -> tuple[int, ...]:
    holders = [r.id for r in sim.robots if r.dock == dock and r.status is Status.CHARGING]
    waiting = sorted(
        (r for r in sim.robots if r.dock == dock and r.status is Status.QUEUED),
        key=lambda r: (r.since_t, r.id),
    )
    return tuple(holders + [r.id for r in waiting])


def take_snapshot(sim: Simulation) -> Snapshot:
    """The snapshot of ``sim`` now (see :meth:`desim.sim.Simulation.snapshot`)."""
    tasks = tuple(
        TaskSnapshot(
            **{**{f.name: getattr(t, f.name) for f in fields(Task)}, "state": t.state.value}
        )
        for t in sorted(sim.tasks.values(), key=lambda t: t.id)
    )
    waiting: list[list[int]] = [[] for _ in range(sim.queue.levels)]
    for t in sim.queue.ordered():
        waiting[t.priority - 1].append(t.id)
    return Snapshot(
        t=float(sim.env.now),
        scenario=sim.scenario.name,
        seed=sim.seed,
        physical=sim.physical,
        robots=tuple(_robot_snapshot(sim, r) for r in sim.robots),
        tasks=tasks,
        waiting=tuple(tuple(w) for w in waiting),
        dock_queues=tuple(_dock_queue(sim, i) for i in range(len(sim.docks))),
        counters=tuple(asdict(sim.counters()).items()),
        deficit=sim.deficit.state(),
        rng=tuple((name, gen.bit_generator.state) for name, gen in sorted(sim.rng.items())),
        fault_rng=tuple(g.bit_generator.state for g in sim.fault_rng),
        preempt_requests=tuple(sim.preempt_requests),
    )


# ---------------------------------------------------------------------- validation
def validate(snap: Snapshot, sim: Simulation) -> None:
    """Refuse a snapshot whose fields contradict each other or the scenario."""
    sc = sim.scenario
    grid = sim.station.grid
    cap = sc.robots.battery_wh
    if len(snap.robots) != sc.robots.count:
        raise SnapshotError(
            f"snapshot has {len(snap.robots)} robots, scenario has {sc.robots.count}"
        )
    _validate_against_station(snap, sim)
    task_ids = {t.id for t in snap.tasks}
    if len(task_ids) != len(snap.tasks):
        raise SnapshotError("snapshot lists a task twice")
    holder: dict[int, int] = {}
    for i, rs in enumerate(snap.robots):
        battery = rs.value("battery_wh")
        if not (0.0 <= battery <= cap + 1e-9) or not (0.0 <= rs.battery_now_wh <= cap + 1e-9):
            raise SnapshotError(f"robots[{i}].battery_wh: {battery} outside [0, {cap}]")
        if not grid.in_bounds(rs.cell) or not grid.is_free(rs.cell):
            raise SnapshotError(f"robots[{i}].cell: {rs.cell} is blocked or outside the map")
        status = Status(rs.status)
        if status in (Status.TRAVELLING, Status.TO_DOCK) and rs.path_waypoints is None:
            raise SnapshotError(f"robots[{i}]: {status.value} without a path")
        task = rs.value("task")
        if task is not None:
            if task not in task_ids:
                raise SnapshotError(f"robots[{i}].task: task {task} is not in the snapshot")
            if task in holder:
                raise SnapshotError(f"task {task} is held by robots {holder[task]} and {i}")
            holder[task] = i
    queued = [tid for level in snap.waiting for tid in level]
    if len(queued) != len(set(queued)):
        raise SnapshotError("a task is twice in the waiting queue")
    for ts in snap.tasks:
        in_q = ts.id in set(queued)
        if (ts.state == TaskState.WAITING.value) != in_q:
            raise SnapshotError(
                f"task {ts.id}: state '{ts.state}' but {'in' if in_q else 'not in'} Q"
            )
        if in_q and ts.id in holder:
            raise SnapshotError(
                f"task {ts.id} is both waiting in Q and held by robot {holder[ts.id]}"
            )
        if ts.state in ("assigned", "in_service") and holder.get(ts.id) != ts.robot:
            raise SnapshotError(
                f"task {ts.id}: state '{ts.state}' but no robot {ts.robot} holds it"
            )
        if not 1 <= ts.priority <= sc.tasks.levels:
            raise SnapshotError(
                f"task {ts.id}.priority: {ts.priority} outside 1..{sc.tasks.levels}"
            )


def _validate_against_station(snap: Snapshot, sim: Simulation) -> None:
    """What the JSON check cannot know: map cells, docks, points, levels and kinds."""
    sc = sim.scenario
    grid = sim.station.grid
    n_docks, n_points = len(sim.station.docks), len(sim.station.points)
    if len(snap.waiting) != sc.tasks.levels:
        raise SnapshotError(f"waiting: {len(snap.waiting)} levels, scenario has {sc.tasks.levels}")
    if len(snap.dock_queues) != n_docks:
        raise SnapshotError(f"dock_queues: {len(snap.dock_queues)} docks, station has {n_docks}")
    if len(snap.fault_rng) != sc.robots.count:
        raise SnapshotError(f"fault_rng: {len(snap.fault_rng)} states for {sc.robots.count} robots")
    for i, rs in enumerate(snap.robots):
        cells = [("next_cell", rs.next_cell)] if rs.next_cell is not None else []
        cells += [(f"path_cells[{k}]", c) for k, c in enumerate(rs.path_cells)]
        for name, cell in cells:
            if not grid.in_bounds(Cell(*cell)):
                raise SnapshotError(f"robots[{i}].{name}: {tuple(cell)} is outside the map")
        dock = rs.value("dock")
        if dock is not None and not 0 <= dock < n_docks:
            raise SnapshotError(f"robots[{i}].record.dock: no dock {dock} (0..{n_docks - 1})")
        for name in ("x", "y"):
            v = rs.value(name)
            size = grid.width if name == "x" else grid.height
            if not -1.0 <= v / grid.cell_m <= size + 1.0:
                raise SnapshotError(f"robots[{i}].record.{name}: {v} is off the map")
    kinds = set(sc.tasks.kinds) | {"alarm"}
    for ts in snap.tasks:
        if not 0 <= ts.point < n_points:
            raise SnapshotError(f"task {ts.id}.point: no point {ts.point} (0..{n_points - 1})")
        if ts.kind not in kinds:
            raise SnapshotError(
                f"task {ts.id}.kind: {ts.kind[:40]!r} is not a kind of the scenario"
            )
        if ts.robot is not None and not 0 <= ts.robot < sc.robots.count:
            raise SnapshotError(f"task {ts.id}.robot: no robot {ts.robot}")


# ---------------------------------------------------------------------- restore
def restore_into(sim: Simulation, snap: Snapshot) -> None:
    """Fill a fresh, unstarted ``sim`` with the state of ``snap`` (its processes are started
    by :meth:`desim.sim.Simulation.from_snapshot`)."""
    from desim.rng import restore_generator

    validate(snap, sim)
    sim.env.restore_clock(snap.t)  # a fresh environment starts at the snapshot's instant
    try:
        counters = Counters(**dict(snap.counters))
    except TypeError as err:
        raise SnapshotError(f"counters: {err}") from None
    sim.restore_counters(counters)
    sim.deficit.restore(snap.deficit)
    sim.rng = {name: restore_generator(state) for name, state in snap.rng}
    sim.fault_rng = [restore_generator(state) for state in snap.fault_rng]
    sim.preempt_requests = [tuple(p) for p in snap.preempt_requests]  # type: ignore[misc]
    for ts in snap.tasks:
        values = {f.name: getattr(ts, f.name) for f in fields(ts)}  # shallow: asdict deep-copies
        values["state"] = TaskState(ts.state)
        sim.tasks[ts.id] = Task(**values)
    for level in snap.waiting:
        for tid in level:
            sim.queue.push(sim.tasks[tid])
    sim.robots = [_robot_from(rs) for rs in snap.robots]
    for dock, robots in enumerate(snap.dock_queues):
        for rid in robots:  # re-request in order: the charging robot gets the dock at once
            sim.robots[rid].dock_request = sim.docks[dock].request()


def _robot_from(rs: RobotSnapshot) -> RobotRecord:
    values = dict(rs.record)
    rid = values.pop("id")
    battery = values.pop("battery_wh")
    x, y = values.pop("x"), values.pop("y")
    r = RobotRecord(rid, Status(rs.status), x, y, Cell(*rs.cell), battery, **values)
    r.next_cell = Cell(*rs.next_cell) if rs.next_cell is not None else None
    if rs.path_waypoints is not None:
        r.path = Path.from_waypoints(rs.path_waypoints)
    r.path_cells = tuple(Cell(*c) for c in rs.path_cells)
    return r


# ---------------------------------------------------------------------- JSON
def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return {"float": repr(value)}
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    return value


def _unjson(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"float"}:
            return float(value["float"])
        return {k: _unjson(v) for k, v in value.items()}
    if isinstance(value, list):
        return tuple(_unjson(v) for v in value)
    return value


def to_dict(snap: Snapshot) -> dict[str, Any]:
    """A JSON-ready dictionary (infinities are written as ``{"float": "inf"}``)."""
    return _jsonable(asdict(snap))


def _state_dict(value: Any) -> Any:
    """RNG states come back from JSON as tuples of pairs; numpy wants nested dicts."""
    if isinstance(value, dict):
        return {k: _state_dict(v) for k, v in value.items()}
    return value


def from_dict(data: dict[str, Any]) -> Snapshot:
    """The inverse of :func:`to_dict`; raises only SnapshotError, naming a missing, unknown or
    bad field (the whole dictionary is checked first, see :mod:`desim.snapshot_schema`)."""
    from desim.snapshot_schema import check_snapshot_dict

    check_snapshot_dict(data)
    try:
        d = {k: _unjson(v) for k, v in data.items()}
        robots = tuple(
            RobotSnapshot(**{**r, "record": tuple(tuple(p) for p in r["record"])})
            for r in (dict(_unjson_keep(x)) for x in data["robots"])
        )
        tasks = tuple(TaskSnapshot(**_unjson_keep(t)) for t in data["tasks"])
        return Snapshot(
            t=float(d["t"]),
            scenario=d["scenario"],
            seed=int(d["seed"]),
            physical=bool(d["physical"]),
            robots=robots,
            tasks=tasks,
            waiting=d["waiting"],
            dock_queues=d["dock_queues"],
            counters=d["counters"],
            deficit=d["deficit"],
            rng=tuple((name, _state_dict(_unjson_keep(state))) for name, state in data["rng"]),
            fault_rng=tuple(_state_dict(_unjson_keep(s)) for s in data["fault_rng"]),
            preempt_requests=d["preempt_requests"],
        )
    except (KeyError, TypeError, ValueError, IndexError, OverflowError) as err:
        raise SnapshotError(f"snapshot data: missing or malformed field ({err})") from None


def _unjson_keep(value: Any) -> Any:
    """Like _unjson but keeps dicts as dicts at the top level (dataclass keyword arguments)."""
    if isinstance(value, dict) and set(value) != {"float"}:
        return {k: _unjson_keep(v) for k, v in value.items()}
    return _unjson(value)
