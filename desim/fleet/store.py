"""The master's durable state: one SQLite file (the standard library's ``sqlite3``, WAL mode).

:class:`MasterStore` keeps what a restarted master needs to go on where it stopped:

- ``meta``: the store's format version and the run's identity (scenario digest, fleet serials,
  seed, policy, the simulated clock's epoch and speed); a store of another run is refused;
- ``tasks``: every task and its state (open ones with all their fields, done and dropped ones
  too, so that the summary accounts for each exactly once);
- ``orders``: every order sent (orderId, orderUpdateId, the AGV, the task, the order's JSON);
  orderIds are never reused; ``order_updates``: every order update sent (orderUpdateId > 0,
  :mod:`desim.fleet.updates`), with the task it appends;
- ``agvs``: each AGV's twin as far as dispatch needs it (its order, task, back-off, pending
  cancel, rejected orders, last report);
- ``intake``: each request accepted on the intake topic (``client/id``, its task, the answer),
  so that a repeated id is the same task across restarts (:mod:`desim.fleet.intake`);
- ``state``: the counters, the header ids the master publishes with and each AGV's last
  accepted header, the task and order sequences, the simulated time reached.

:meth:`MasterStore.commit` writes what changed since the last commit in one transaction; the
bus node commits before it publishes the messages a change caused (publish after commit), so
that a crash between the two loses nothing and repeats nothing that matters. On restart
:meth:`MasterStore.load` gives the state back (:func:`restore`): every AGV is re-adopted from
its next state (:meth:`desim.fleet.twin.FleetTwin._readopt`).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sqlite3
from pathlib import Path
from typing import TYPE_CHECKING, Any

from desim.fleet.messages import Order
from desim.records import Task, TaskState
from desim.scenario import Scenario

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore

__all__ = ["FORMAT", "MasterStore", "StoreError", "default_store_path", "identity_of", "restore"]

#: the store's format; a store of another format is refused
FORMAT = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS tasks (id INTEGER PRIMARY KEY, state TEXT NOT NULL, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS orders (
    order_id TEXT PRIMARY KEY, order_update_id INTEGER NOT NULL, serial TEXT NOT NULL,
    task INTEGER, payload TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS order_updates (
    order_id TEXT NOT NULL, order_update_id INTEGER NOT NULL, serial TEXT NOT NULL,
    task INTEGER, payload TEXT NOT NULL, PRIMARY KEY (order_id, order_update_id));
CREATE TABLE IF NOT EXISTS agvs (serial TEXT PRIMARY KEY, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS state (key TEXT PRIMARY KEY, data TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS intake (key TEXT PRIMARY KEY, task INTEGER NOT NULL, answer TEXT NOT NULL);
"""

#: the twin's fields that the store keeps (the rest is rebuilt from the AGV's next state)
_AGV_FIELDS = (
    "x",
    "y",
    "theta",
    "battery_wh",
    "charging",
    "driving",
    "seen",
    "fault",
    "fatal",
    "reported_order",
    "pending_nodes",
    "pending_edges",
    "running_actions",
    "action_status",
    "order_kind",
    "task",
    "dock",
    "order_sent_t",
    "hold_until_t",
    "position_ok",
    "accepted",
    "resends",
    "backoff_s",
    "backoff_until_t",
    "order_times",
    "cancel_id",
    "cancel_order",
    "cancel_sent_t",
    "preempt_for",
)


class StoreError(ValueError):
    """A store that cannot be used (another run's, another format, damaged)."""


def identity_of(
    scenario: Scenario,
    seed: int,
    policy: str,
    serials: list[str],
    site: dict[str, Any] | None = None,
    plan: str | None = None,
) -> dict[str, Any]:
    """What a store must match to be resumed: the scenario (digest of its every field), the
    fleet's serials, the seed, the policy; ``site``: a fleet file's identity (its
    (manufacturer, serialNumber) list, mapId, frame and discover slots), absent without one;
    ``plan``: the inspection plan's digest (:meth:`desim.fleet.plan.PlanSchedule.digest`),
    absent without one."""
    digest = hashlib.sha256(scenario.model_dump_json().encode()).hexdigest()[:16]
    out: dict[str, Any] = {
        "format": FORMAT,
        "scenario": scenario.name,
        "scenario_digest": digest,
        "fleet": list(serials),
        "seed": seed,
        "policy": policy,
    }
    if site is not None:
        out["site"] = site
    if plan is not None:
        out["plan"] = plan
    return out


def default_store_path(scenario: Scenario, seed: int) -> Path:
    """``$XDG_STATE_HOME/gastwin/master-<scenario>-s<seed>.sqlite`` (``~/.local/state`` when
    unset): the same command finds its store again."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(
        os.path.expanduser("~"), ".local", "state"
    )
    return Path(base) / "gastwin" / f"master-{scenario.name}-s{seed}.sqlite"


def _num(v: float) -> Any:
    """JSON has no infinities: -inf/inf/nan as strings."""
    return v if math.isfinite(v) else repr(v)


def _unnum(v: Any) -> Any:
    return float(v) if isinstance(v, str) and v in ("inf", "-inf", "nan") else v


def _task_row(t: Task) -> str:
    return json.dumps(
        [
            t.id,
            t.point,
            t.kind,
            t.priority,
            t.arrival_t,
            t.service_s,
            t.inspect_wh,
            t.deadline_t,
            t.emergent,
            t.remaining_s,
            t.state.value,
            t.robot,
            t.start_t,
        ]
    )


def _task_of(row: str) -> Task:
    v = json.loads(row)
    return Task(
        int(v[0]),
        int(v[1]),
        str(v[2]),
        int(v[3]),
        float(v[4]),
        float(v[5]),
        float(v[6]),
        v[7],
        bool(v[8]),
        float(v[9]),
        TaskState(v[10]),
        v[11],
        v[12],
    )


class MasterStore:
    """The store at ``path`` for a run of ``identity`` (:func:`identity_of`). A new file is
    created; an existing one must be a store of the same run and format, whole, or
    :class:`StoreError` says why (it is never replaced)."""

    def __init__(self, path: str | os.PathLike, identity: dict[str, Any]):
        self.path = Path(path)
        self.identity = identity
        exists = self.path.exists()
        if exists and self.path.stat().st_size == 0:
            raise StoreError(f"--store: {self.path}: empty file, not a master store")
        try:
            if not exists:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        except (OSError, sqlite3.Error) as err:
            raise StoreError(f"--store: {self.path}: cannot open ({err})") from None
        try:
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=NORMAL")
            if exists:
                ok = self.db.execute("PRAGMA quick_check").fetchone()[0]
                if ok != "ok":
                    raise StoreError(f"--store: {self.path}: damaged ({ok})")
                tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master")}
                if "meta" not in tables:
                    raise StoreError(f"--store: {self.path}: not a master store")
            self.db.executescript(_SCHEMA)
            meta = dict(self.db.execute("SELECT key, value FROM meta"))
        except sqlite3.DatabaseError as err:
            raise StoreError(f"--store: {self.path}: damaged or not SQLite ({err})") from None
        if exists and "identity" not in meta:
            raise StoreError(f"--store: {self.path}: not a master store (no identity)")
        if "identity" in meta:
            stored = json.loads(meta["identity"])
            if stored.get("format") != FORMAT:
                raise StoreError(
                    f"--store: {self.path}: format {stored.get('format')}, this master "
                    f"reads format {FORMAT}"
                )
            for key in ("scenario", "scenario_digest", "fleet", "seed", "policy", "plan"):
                if stored.get(key) != identity.get(key):
                    raise StoreError(
                        f"--store: {self.path}: a store of another run ({key} "
                        f"{stored.get(key)!r}, this run {identity.get(key)!r}); remove it or "
                        "pass another --store"
                    )
        else:
            with self.db:
                self.db.execute("BEGIN")
                self.db.execute("INSERT INTO meta VALUES ('identity', ?)", (json.dumps(identity),))
        self.meta = meta
        self._written: dict[tuple[str, Any], str] = {}
        self._task_keys: dict[int, tuple] = {}
        self._agv_keys: dict[str, tuple] = {}
        self.commits = 0

    # ------------------------------------------------------------------ meta
    def clock(self) -> dict[str, Any] | None:
        """The stored clock (``epoch`` ISO 8601, ``speed``), None for a new store."""
        return json.loads(self.meta["clock"]) if "clock" in self.meta else None

    def set_clock(self, epoch: str, speed: float) -> None:
        """Store the run's clock (``epoch`` ISO 8601, ``speed``)."""
        value = json.dumps({"epoch": epoch, "speed": speed})
        self.db.execute("INSERT OR REPLACE INTO meta VALUES ('clock', ?)", (value,))
        self.meta["clock"] = value

    def fresh(self) -> bool:
        """Whether the store holds no state yet (a new run, not a resume)."""
        return self.db.execute("SELECT count(*) FROM state").fetchone()[0] == 0

    # ------------------------------------------------------------------ writing
    def commit(self, core: MasterCore, full: bool = True) -> None:
        """Write what changed in ``core`` since the last commit, in one transaction. ``full``
        False (the commit before each batch of messages): only what those messages depend on
        (tasks, orders, each AGV's order, task, back-off and cancel, the sequences and the
        header ids it publishes with); the AGVs' last reports, the counters and the last
        accepted headers go with the next full commit (the bus node makes one every
        ``commit_every_s``; a restart rebuilds the reports from the AGVs' next states)."""
        rows = self._task_rows(core) + self._agv_rows(core, full) + self._state_rows(core, full)
        changed = [r for r in rows if self._written.get((r[0], r[1])) != r[2]]
        new_orders = list(core._orders_out)
        new_intake = list(core._intake_out)
        if not changed and not new_orders and not new_intake:
            return
        self._write(changed, new_orders, new_intake)
        for table, key, data in changed:
            self._written[(table, key)] = data
        del core._orders_out[: len(new_orders)]
        del core._intake_out[: len(new_intake)]
        core._stored_done, core._stored_dropped = len(core.completed), len(core.dropped)
        self.commits += 1

    def _task_rows(self, core: MasterCore) -> list[tuple[str, Any, str]]:
        """The rows of the tasks changed since the last commit, then those done and dropped."""
        rows: list[tuple[str, Any, str]] = []
        for t in core.tasks.values():
            tkey = (t.state, t.robot, t.start_t, t.remaining_s)
            if self._task_keys.get(t.id) != tkey:
                self._task_keys[t.id] = tkey
                rows.append(("tasks", t.id, _task_row(t)))
        for tid in core.completed[core._stored_done :]:
            rows.append(("tasks", tid, "done"))
        for tid in core.dropped[core._stored_dropped :]:
            rows.append(("tasks", tid, "dropped"))
        return rows

    def _agv_rows(self, core: MasterCore, full: bool) -> list[tuple[str, Any, str]]:
        """The rows of the AGVs whose order state (order, task, dock, fault, cancel, back-off
        and the like) changed since the last commit; every taken slot's when ``full``."""
        rows: list[tuple[str, Any, str]] = []
        for a in core.agvs:
            if a.vacant:  # a --discover slot nobody took: nothing to keep
                continue
            akey = (
                a.order.orderId if a.order is not None else None,
                a.order_kind,
                a.task,
                a.dock,
                a.fault,
                a.cancel_id,
                a.accepted,
                a.resends,
                a.backoff_until_t,
                a.hold_until_t,
                a.position_ok,
                len(a.rejected),
                a.order.orderUpdateId if a.order is not None else None,
                a.next_task,
            )
            if not full and self._agv_keys.get(a.serial) == akey:
                continue
            self._agv_keys[a.serial] = akey
            d = {f: getattr(a, f) for f in _AGV_FIELDS}
            for f in ("x", "y", "theta", "battery_wh"):
                d[f] = _num(d[f])
            for f in ("order_sent_t", "hold_until_t", "backoff_until_t", "cancel_sent_t"):
                d[f] = _num(d[f])
            d["order_id"] = a.order.orderId if a.order is not None else None
            if a.order is not None and a.order.orderUpdateId:  # desim.fleet.updates
                d |= _update_fields(a)
            d["rejected"] = sorted(a.rejected)[-64:]
            d["error_keys"] = sorted(list(k) for k in a.error_keys)
            d["t_state"] = _num(a.t_state)
            rows.append(("agvs", a.serial, json.dumps(d, sort_keys=True)))
        return rows

    def _state_rows(self, core: MasterCore, full: bool) -> list[tuple[str, Any, str]]:
        """The rows of the core's own state (its counters and last headers too when ``full``
        or at the first commit)."""
        rows: list[tuple[str, Any, str]] = []
        state: dict[str, Any] = {
            "now": core.now,
            "next_task_id": core.next_task_id,
            "order_seq": core._order_seq,
            "schedule_taken": core._schedule_taken,
            "headers": dict(core._headers._next),
            "preempt_asked": sorted(core._preempt_asked),
            "alarm_ids": sorted(core._alarm_ids)[-10_000:],
            "cancel_pending": [a.serial for a in core._cancel_pending],
        }
        if core.discover:  # the slots --discover gave away (restored before the AGVs)
            state["discovered"] = [
                [a.index, a.manufacturer, a.serial, core.vda_version(a)]
                for a in core.agvs
                if not a.vacant
            ][len(core.fleet.agvs) if core.fleet is not None else 0 :]
        if full or self.commits == 0:
            state |= {
                "counts": dict(core.counts),
                "rejected": dict(core.rejected),
                "ignored": dict(core.ignored),
                "last_header": [
                    [s, sub, h, _num(t)] for (s, sub), (h, t) in core._last_header.items()
                ],
                "wills": sorted([list(w) for w in core._wills])[-4 * len(core.agvs) :],
            }
        for name, value in state.items():
            rows.append(("state", name, json.dumps(value, sort_keys=True)))
        return rows

    def _write(self, changed: list, new_orders: list, new_intake: list) -> None:
        """Write ``changed`` rows, new orders and intake answers in one transaction."""
        db = self.db
        db.execute("BEGIN")
        try:
            for table, key, data in changed:
                if table == "tasks":
                    state_ = data if data in ("done", "dropped") else json.loads(data)[10]
                    db.execute("INSERT OR REPLACE INTO tasks VALUES (?, ?, ?)", (key, state_, data))
                elif table == "agvs":
                    db.execute("INSERT OR REPLACE INTO agvs VALUES (?, ?)", (key, data))
                else:
                    db.execute("INSERT OR REPLACE INTO state VALUES (?, ?)", (key, data))
            for order_id, update_id, serial, task, payload in new_orders:
                db.execute(
                    "INSERT OR REPLACE INTO "
                    + ("order_updates" if update_id else "orders")
                    + " VALUES (?, ?, ?, ?, ?)",
                    (order_id, update_id, serial, task, payload),
                )
            for key, task, answer in new_intake:
                db.execute("INSERT OR REPLACE INTO intake VALUES (?, ?, ?)", (key, task, answer))
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    def close(self) -> None:
        """Close the database file."""
        self.db.close()

    # ------------------------------------------------------------------ reading
    def load(self) -> dict[str, Any]:
        """The stored state: ``state`` (key -> value), ``tasks`` (id -> (state, row)),
        ``orders`` (orderId -> (serial, task, payload)), ``agvs`` (serial -> dict)."""
        try:
            return {
                "state": {k: json.loads(v) for k, v in self.db.execute("SELECT * FROM state")},
                "tasks": {i: (s, d) for i, s, d in self.db.execute("SELECT * FROM tasks")},
                "orders": {
                    o: (s, t, p)
                    for o, _, s, t, p in self.db.execute("SELECT * FROM orders ORDER BY rowid")
                },
                "agvs": {s: json.loads(d) for s, d in self.db.execute("SELECT * FROM agvs")},
                "intake": {k: json.loads(a) for k, _, a in self.db.execute("SELECT * FROM intake")},
                "updates": {
                    (o, u): (s, t, p)
                    for o, u, s, t, p in self.db.execute(
                        "SELECT * FROM order_updates ORDER BY rowid"
                    )
                },
            }
        except (sqlite3.DatabaseError, ValueError, TypeError) as err:
            raise StoreError(f"--store: {self.path}: damaged ({err})") from None


def _update_fields(a: Any) -> dict[str, Any]:
    """What the store keeps of an AGV whose order was updated: the update it was sent, the
    one its last state showed, the one it extends until shown, the work it appends."""
    prev = a.prev_order.orderUpdateId if a.prev_order is not None else None
    return {
        "order_update_id": a.order.orderUpdateId,
        "reported_update": a.reported_update,
        "prev_update_id": prev,
        "next_kind": a.next_kind,
        "next_task": a.next_task,
        "next_dock": a.next_dock,
    }


def _restore_update(agv: Any, d: dict, orders: dict, updates: dict) -> None:
    """The updated order of ``agv`` back from the store (the path of appended work is not
    kept: the twin predicts from the AGV's reports until its next order)."""
    oid, uid = d["order_id"], int(d["order_update_id"])
    agv.order = Order.model_validate_json(updates[(oid, uid)][2])
    prev = d.get("prev_update_id")
    if prev is not None:
        payload = orders[oid][2] if prev == 0 else updates[(oid, int(prev))][2]
        agv.prev_order = Order.model_validate_json(payload)
    agv.reported_update = int(d.get("reported_update", 0))
    agv.next_kind = d.get("next_kind", "")
    agv.next_task, agv.next_dock = d.get("next_task"), d.get("next_dock")


def restore(core: MasterCore, data: dict[str, Any]) -> None:
    """Put the stored state into a fresh ``core`` (built for the same run)."""
    st = data["state"]
    try:
        core.now = float(st["now"])
        core.next_task_id = int(st["next_task_id"])
        core._order_seq = int(st["order_seq"])
        core.counts.update(st["counts"])
        # the other counters may be up to one full commit stale after a crash; the tasks
        # generated are the ids given out, committed with the tasks themselves
        core.counts["generated"] = core.next_task_id
        core.rejected.update(st["rejected"])
        core.ignored.update(st["ignored"])
        core._headers._next.update(st["headers"])
        for s, sub, h, t in st["last_header"]:
            core._last_header[(s, sub)] = (int(h), float(_unnum(t)))
        core._preempt_asked = set(st["preempt_asked"])
        core._wills = {(s, int(h), ts) for s, h, ts in st["wills"]}
        core._alarm_ids = set(st["alarm_ids"])
        core._intake_ids = dict(data.get("intake", {}))
        # the routine arrivals already taken: the schedule replays them, the master skips them
        core._schedule_taken = int(st["schedule_taken"])
        replay = core.schedule.advance(core.now)
        if len(replay) != core._schedule_taken:
            raise StoreError(
                f"--store: the schedule replays {len(replay)} arrivals, the store took "
                f"{core._schedule_taken}"
            )
        for tid in sorted(data["tasks"]):
            state, row = data["tasks"][tid]
            if state == "done":
                core.completed.append(tid)
            elif state == "dropped":
                core.dropped.append(tid)
            else:
                task = _task_of(row)
                core.tasks[task.id] = task
                if task.state is TaskState.WAITING:
                    core.queue.push(task)
        core._stored_done, core._stored_dropped = len(core.completed), len(core.dropped)
        orders = data["orders"]
        updates = data.get("updates", {})
        sent = [(oid, *row) for oid, row in orders.items()]
        sent += [(oid, *row) for (oid, _update), row in updates.items()]
        for order_id, serial, task, payload in sent:
            for node in json.loads(payload)["nodes"]:
                for act in node.get("actions", []):
                    core._action_owner[act["actionId"]] = (order_id, serial)
                    if task is not None and act.get("actionType") == "inspect":
                        core._task_of_action[act["actionId"]] = task
        for index, manufacturer, serial, *version in st.get("discovered", []):
            core._admit(core.agvs[int(index)], manufacturer, serial, *version)
        by_serial = {a.serial: a for a in core.agvs}
        for serial, d in data["agvs"].items():
            agv = by_serial[serial]
            for f in _AGV_FIELDS:
                value = d[f]
                setattr(agv, f, _unnum(value) if isinstance(value, str) else value)
            agv.fault, agv.fatal = d["fault"], d["fatal"]
            agv.rejected = set(d["rejected"])
            agv.error_keys = frozenset(tuple(k) for k in d["error_keys"])
            oid = d["order_id"]
            agv.order = Order.model_validate_json(orders[oid][2]) if oid in orders else None
            if agv.order is not None and d.get("order_update_id"):
                _restore_update(agv, d, orders, updates)
            if agv.order is None:
                agv.order_kind, agv.task = "", None
            agv.t_state = core.now  # not stale for having been away while the master was
            agv.readopt = True
        core._cancel_pending = [by_serial[s] for s in st["cancel_pending"]]
    except (KeyError, ValueError, TypeError, IndexError) as err:
        raise StoreError(f"--store: damaged state ({type(err).__name__}: {err})") from None
    core.counts["restarts"] += 1
