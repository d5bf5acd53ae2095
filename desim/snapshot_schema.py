"""The complete check of a snapshot's JSON form (issue 15), before anything is built from it.

:func:`check_snapshot_dict` walks the dictionary that :func:`desim.snapshot.to_dict` writes:
every field present and no other, every type exact (a boolean is not a number, a number is not
a boolean), every number finite unless the field may be infinite (an end time not yet set),
every time within [0, t] or [t, inf) as its meaning requires, every id it references present.
It raises only :class:`~desim.errors.SnapshotError`, naming the field (``robots[1].record.
battery_wh``). What depends on the scenario (map cells, docks, points, levels) is checked at
restore (:func:`desim.snapshot.validate`).
"""

from __future__ import annotations

import math
from typing import Any

from desim.errors import SnapshotError
from desim.records import Status, TaskState

__all__ = ["check_snapshot_dict"]

MAX_ITEMS = 1_000_000  # robots, tasks, waypoints, path cells
MAX_TIME_S = 1e12
MAX_ID = 2**53  # exact in a float: ids stay integers through any JSON reader
_OPEN_STATES = {TaskState.WAITING.value, TaskState.ASSIGNED.value, TaskState.IN_SERVICE.value}
_MOVING = {Status.TRAVELLING.value, Status.TO_DOCK.value}
_DOCKED = {Status.QUEUED.value, Status.CHARGING.value}

# fields of a robot record: (kind, may be None); kinds below
_RECORD = {
    "id": ("id", False),
    "x": ("coord", False),
    "y": ("coord", False),
    "battery_wh": ("nonneg", False),
    "since_t": ("past", False),
    "task": ("id", True),
    "leg_speed_mps": ("nonneg", False),
    "leg_wh_per_m": ("nonneg", False),
    "leg_stop_m": ("nonneg", False),
    "leg_end_t": ("future", False),
    "service_end_t": ("future", False),
    "service_wh": ("nonneg", False),
    "service_factor": ("nonneg", False),
    "dock": ("id", True),
    "charge_end_t": ("future", False),
    "repair_end_t": ("future", False),
    "fault_cause": ("str", False),
    "hold_until_t": ("time", False),
    "next_fault_t": ("future", False),
    "distance_m": ("nonneg", False),
}
_COUNTERS = {
    "next_task_id": "id",
    "next_routine_t": "future",
    "next_emergent_t": "future",
    "generated": "id",
    "completed": "id",
    "energy_wh": "nonneg",
    "backlog_min": "nonneg",
    "backlog_t": "past",
    "finished": "bool",
    "decisions": "id",
}
_TASK = {
    "id": ("id", False),
    "point": ("id", False),
    "kind": ("str", False),
    "priority": ("id", False),
    "arrival_t": ("past", False),
    "service_s": ("nonneg", False),
    "inspect_wh": ("nonneg", False),
    "deadline_t": ("time", True),
    "emergent": ("bool", False),
    "remaining_s": ("nonneg", False),
    "state": ("str", False),
    "robot": ("id", True),
    "start_t": ("past", True),
}
_TOP = (
    "t",
    "scenario",
    "seed",
    "physical",
    "robots",
    "tasks",
    "waiting",
    "dock_queues",
    "counters",
    "deficit",
    "rng",
    "fault_rng",
    "preempt_requests",
)
_ROBOT = (
    "status",
    "cell",
    "next_cell",
    "path_waypoints",
    "path_cells",
    "record",
    "x_now",
    "y_now",
    "battery_now_wh",
)


def _fail(where: str, what: str) -> SnapshotError:
    return SnapshotError(f"snapshot field '{where}': {what}")


def _float(value: Any, where: str, *, infinite: bool = False) -> float:
    """A JSON number (int or float, not bool) or an encoded infinity ``{"float": "inf"}``."""
    if isinstance(value, dict) and set(value) == {"float"} and value["float"] in ("inf",):
        if infinite:
            return math.inf
        raise _fail(where, "must be finite")
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(where, f"expected a number, found {type(value).__name__}")
    x = float(value)
    if not math.isfinite(x):
        raise _fail(where, "must be finite")
    return x


def _int(value: Any, where: str, lo: int = 0, hi: int = MAX_ID) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _fail(where, f"expected an integer, found {type(value).__name__}")
    if not lo <= value <= hi:
        raise _fail(where, f"{value} outside {lo}..{hi}")
    return value


def _list(value: Any, where: str, n: int | None = None, limit: int = MAX_ITEMS) -> list[Any]:
    if not isinstance(value, list | tuple):
        raise _fail(where, f"expected a list, found {type(value).__name__}")
    if n is not None and len(value) != n:
        raise _fail(where, f"expected {n} items, found {len(value)}")
    if len(value) > limit:
        raise _fail(where, f"more than {limit} items")
    return list(value)


def _keys(value: Any, where: str, keys: tuple[str, ...] | dict) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(where, f"expected an object, found {type(value).__name__}")
    missing = [k for k in keys if k not in value]
    if missing:
        raise _fail(f"{where}.{missing[0]}" if where else missing[0], "missing")
    extra = sorted(str(k) for k in value if k not in keys)
    if extra:
        raise _fail(f"{where}.{extra[0]}" if where else extra[0], "unknown field")
    return value


def _pairs(value: Any, where: str, names: dict) -> dict[str, Any]:
    """A list of [name, value] pairs with exactly ``names``, in any order, each once."""
    out: dict[str, Any] = {}
    for i, pair in enumerate(_list(value, where, limit=len(names))):
        p = _list(pair, f"{where}[{i}]", 2)
        if not isinstance(p[0], str) or p[0] not in names:
            raise _fail(f"{where}[{i}]", f"unknown name {str(p[0])[:40]!r}")
        if p[0] in out:
            raise _fail(f"{where}.{p[0]}", "given twice")
        out[p[0]] = p[1]
    return _keys(out, where, tuple(names))


def _typed(value: Any, where: str, kind: str, t: float, nullable: bool) -> Any:
    """Check one value of kind id | coord | nonneg | past | future | time | str | bool."""
    if value is None:
        if nullable:
            return None
        raise _fail(where, "must not be null")
    if kind == "id":
        return _int(value, where)
    if kind == "str":
        if not isinstance(value, str) or len(value) > 200:
            raise _fail(where, "expected a string of at most 200 characters")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise _fail(where, f"expected true or false, found {type(value).__name__}")
        return value
    x = _float(value, where, infinite=kind == "future")
    if kind == "coord" and abs(x) > 1e9:
        raise _fail(where, f"{x} is not a position on a map")
    if kind in ("nonneg", "past", "time") and not 0.0 <= x <= MAX_TIME_S:
        raise _fail(where, f"{x} outside [0, {MAX_TIME_S:g}]")
    if kind == "past" and x > t + 1e-6:
        raise _fail(where, f"{x} is after the snapshot's t={t}")
    if kind == "future" and x < 0:
        raise _fail(where, f"{x} is negative")
    return x


def _cell(value: Any, where: str) -> tuple[int, int]:
    p = _list(value, where, 2)
    return (_int(p[0], f"{where}[0]", 0, 10**6), _int(p[1], f"{where}[1]", 0, 10**6))


def _robot(rs: Any, i: int, t: float) -> dict[str, Any]:
    where = f"robots[{i}]"
    _keys(rs, where, _ROBOT)
    status = rs["status"]
    if not isinstance(status, str) or status not in {s.value for s in Status}:
        raise _fail(f"{where}.status", f"{str(status)[:40]!r} is not a robot status")
    _cell(rs["cell"], f"{where}.cell")
    if rs["next_cell"] is not None:
        _cell(rs["next_cell"], f"{where}.next_cell")
    if rs["path_waypoints"] is not None:
        wps = _list(rs["path_waypoints"], f"{where}.path_waypoints")
        if not wps:
            raise _fail(f"{where}.path_waypoints", "an empty path")
        for k, wp in enumerate(wps):
            p = _list(wp, f"{where}.path_waypoints[{k}]", 2)
            for j in (0, 1):
                _typed(p[j], f"{where}.path_waypoints[{k}][{j}]", "coord", t, False)
    for k, c in enumerate(_list(rs["path_cells"], f"{where}.path_cells")):
        _cell(c, f"{where}.path_cells[{k}]")
    rec = _pairs(rs["record"], f"{where}.record", _RECORD)
    values = {
        name: _typed(rec[name], f"{where}.record.{name}", kind, t, nullable)
        for name, (kind, nullable) in _RECORD.items()
    }
    if values["id"] != i:
        raise _fail(f"{where}.record.id", f"{values['id']} but the robot is number {i}")
    for name in ("x_now", "y_now"):
        _typed(rs[name], f"{where}.{name}", "coord", t, False)
    _typed(rs["battery_now_wh"], f"{where}.battery_now_wh", "nonneg", t, False)
    ends = {
        Status.TRAVELLING.value: "leg_end_t",
        Status.TO_DOCK.value: "leg_end_t",
        Status.INSPECTING.value: "service_end_t",
        Status.CHARGING.value: "charge_end_t",
        Status.FAILED.value: "repair_end_t",
    }
    if status in ends:
        end = values[ends[status]]
        if not math.isfinite(end) or end < t:
            raise _fail(f"{where}.record.{ends[status]}", f"{end} for a robot {status} at t={t}")
    if values["next_fault_t"] < t:
        raise _fail(f"{where}.record.next_fault_t", f"{values['next_fault_t']} is before t={t}")
    if status in _MOVING and rs["path_waypoints"] is None:
        raise _fail(f"{where}.path_waypoints", f"a robot {status} without a path")
    if status == Status.INSPECTING.value and values["task"] is None:
        raise _fail(f"{where}.record.task", "a robot inspecting without a task")
    if status in _DOCKED and values["dock"] is None:
        raise _fail(f"{where}.record.dock", f"a robot {status} without a dock")
    return values


def _task(ts: Any, k: int, t: float, n_robots: int) -> dict[str, Any]:
    where = f"tasks[{k}]"
    _keys(ts, where, tuple(_TASK))
    v = {
        name: _typed(ts[name], f"{where}.{name}", kind, t, nullable)
        for name, (kind, nullable) in _TASK.items()
    }
    if v["state"] not in _OPEN_STATES:
        raise _fail(f"{where}.state", f"{v['state'][:40]!r} is not an open task state")
    if not 1 <= v["priority"] <= 9:
        raise _fail(f"{where}.priority", f"{v['priority']} outside 1..9")
    if v["service_s"] <= 0:
        raise _fail(f"{where}.service_s", "must be positive")
    if v["remaining_s"] > v["service_s"] * (1 + 1e-9) + 1e-9:
        raise _fail(f"{where}.remaining_s", f"{v['remaining_s']} above service_s {v['service_s']}")
    if v["robot"] is not None and v["robot"] >= n_robots:
        raise _fail(f"{where}.robot", f"no robot {v['robot']} (robots 0..{n_robots - 1})")
    if (v["state"] == "waiting") != (v["robot"] is None):
        raise _fail(f"{where}.robot", f"{v['robot']} for a task {v['state']}")
    if v["deadline_t"] is not None and v["deadline_t"] < v["arrival_t"]:
        raise _fail(f"{where}.deadline_t", "before the task's arrival")
    if v["start_t"] is not None and v["start_t"] < v["arrival_t"] - 1e-6:
        raise _fail(f"{where}.start_t", "before the task's arrival")
    return v


def check_snapshot_dict(data: Any) -> None:
    """Raise SnapshotError naming the first field of ``data`` that is missing, unknown, of the
    wrong type, out of range, or referencing a robot or task that does not exist."""
    _keys(data, "", _TOP)
    t = _float(data["t"], "t")
    if not 0.0 <= t <= MAX_TIME_S:
        raise _fail("t", f"{t} outside [0, {MAX_TIME_S:g}]")
    _typed(data["scenario"], "scenario", "str", t, False)
    _int(data["seed"], "seed", 0, 2**64)
    _typed(data["physical"], "physical", "bool", t, False)
    robots_data = _list(data["robots"], "robots", limit=10_000)
    if not robots_data:
        raise _fail("robots", "no robot")
    n = len(robots_data)
    robots = [_robot(rs, i, t) for i, rs in enumerate(robots_data)]
    tasks = [_task(ts, k, t, n) for k, ts in enumerate(_list(data["tasks"], "tasks"))]
    by_id = _tasks_by_id(tasks)
    _check_holders(robots, by_id)
    _check_waiting(data, by_id)
    _check_docks(data, robots_data, robots)
    c = _check_counters(data, by_id, t)
    deficit = _list(data["deficit"], "deficit", 3)
    _typed(deficit[0], "deficit[0]", "nonneg", t, False)
    _int(deficit[1], "deficit[1]", 0, 10**12)
    _typed(deficit[2], "deficit[2]", "nonneg", t, False)
    _rng_states(data, n)
    for j, pr in enumerate(_list(data["preempt_requests"], "preempt_requests", limit=10_000)):
        p = _list(pr, f"preempt_requests[{j}]", 2)
        _int(p[0], f"preempt_requests[{j}][0]", 0, n - 1)
        _int(p[1], f"preempt_requests[{j}][1]", 0, max(c["next_task_id"] - 1, 0))


def _tasks_by_id(tasks: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """The checked tasks by id (an id listed twice is an error)."""
    by_id: dict[int, dict[str, Any]] = {}
    for k, task in enumerate(tasks):
        if task["id"] in by_id:
            raise _fail(f"tasks[{k}].id", f"task {task['id']} listed twice")
        by_id[task["id"]] = task
    return by_id


def _check_holders(robots: list[dict[str, Any]], by_id: dict[int, dict[str, Any]]) -> None:
    """A robot's task exists and names it; a task's robot holds it."""
    for i, r in enumerate(robots):
        tid = r["task"]
        if tid is None:
            continue
        if tid not in by_id:
            raise _fail(f"robots[{i}].record.task", f"task {tid} is not in the snapshot")
        if by_id[tid]["robot"] != i:
            raise _fail(f"robots[{i}].record.task", f"task {tid} names robot {by_id[tid]['robot']}")
    for tid, task in by_id.items():
        holder = task["robot"]
        if holder is not None and robots[holder]["task"] != tid:
            raise _fail(f"tasks[id={tid}].robot", f"robot {holder} does not hold task {tid}")


def _check_waiting(data: dict[str, Any], by_id: dict[int, dict[str, Any]]) -> None:
    """Q: every waiting task once, at its priority's level, and nothing else."""
    levels = _list(data["waiting"], "waiting", limit=9)
    if not levels:
        raise _fail("waiting", "no priority level")
    seen: set[int] = set()
    for lv, level in enumerate(levels):
        for j, tid in enumerate(_list(level, f"waiting[{lv}]")):
            _int(tid, f"waiting[{lv}][{j}]")
            if tid not in by_id or by_id[tid]["state"] != "waiting":
                raise _fail(f"waiting[{lv}][{j}]", f"task {tid} is not a waiting task")
            if tid in seen:
                raise _fail(f"waiting[{lv}][{j}]", f"task {tid} is twice in Q")
            if by_id[tid]["priority"] != lv + 1:
                raise _fail(
                    f"waiting[{lv}][{j}]", f"task {tid} has priority {by_id[tid]['priority']}"
                )
            seen.add(tid)
    for tid, task in by_id.items():
        if task["state"] == "waiting" and tid not in seen:
            raise _fail(f"tasks[id={tid}].state", "waiting but not in Q")


def _check_docks(
    data: dict[str, Any], robots_data: list[Any], robots: list[dict[str, Any]]
) -> None:
    """The dock queues: each docked robot once, at its own dock, a charging one first."""
    n = len(robots_data)
    docked: set[int] = set()
    for d, queue in enumerate(_list(data["dock_queues"], "dock_queues", limit=10_000)):
        for j, rid in enumerate(_list(queue, f"dock_queues[{d}]")):
            _int(rid, f"dock_queues[{d}][{j}]", 0, n - 1)
            st = robots_data[rid]["status"]
            if rid in docked or st not in _DOCKED or robots[rid]["dock"] != d:
                raise _fail(f"dock_queues[{d}][{j}]", f"robot {rid} ({st}) does not wait here")
            if st == Status.CHARGING.value and j != 0:
                raise _fail(f"dock_queues[{d}][{j}]", f"charging robot {rid} is not first")
            docked.add(rid)
    for i, rs in enumerate(robots_data):
        if rs["status"] in _DOCKED and i not in docked:
            raise _fail(f"robots[{i}].status", f"{rs['status']} but in no dock queue")


def _check_counters(
    data: dict[str, Any], by_id: dict[int, dict[str, Any]], t: float
) -> dict[str, Any]:
    """The counters, consistent with the tasks and the clock; their values."""
    counters = _pairs(data["counters"], "counters", _COUNTERS)
    c = {k: _typed(counters[k], f"counters.{k}", kind, t, False) for k, kind in _COUNTERS.items()}
    if by_id and c["next_task_id"] <= max(by_id):
        raise _fail("counters.next_task_id", f"{c['next_task_id']} would reuse task {max(by_id)}")
    if c["completed"] + len(by_id) > c["generated"]:
        raise _fail("counters.generated", f"{c['generated']} below completed + open tasks")
    if c["generated"] > c["next_task_id"]:
        raise _fail("counters.generated", "more tasks generated than ids given")
    for name in ("next_routine_t", "next_emergent_t"):
        if c[name] < t:
            raise _fail(f"counters.{name}", f"{c[name]} is before t={t}")
    return c


def _rng_states(data: dict[str, Any], n_robots: int) -> None:
    from desim.rng import restore_generator

    names = {"routine": "", "emergent": "", "noise": ""}
    states = _pairs(data["rng"], "rng", names)
    faults = _list(data["fault_rng"], "fault_rng", limit=10_000)
    if len(faults) != n_robots:
        raise _fail("fault_rng", f"{len(faults)} states for {n_robots} robots")
    items = [(f"rng.{k}", v) for k, v in states.items()]
    items += [(f"fault_rng[{i}]", v) for i, v in enumerate(faults)]
    for where, state in items:
        try:
            restore_generator(_plain(state))
        except (KeyError, TypeError, ValueError, OverflowError, AttributeError) as err:
            raise _fail(where, f"not a PCG64 generator state ({str(err)[:60]})") from None


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value
