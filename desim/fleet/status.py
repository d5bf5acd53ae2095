"""The master's status for the site's systems: ``gastwin/v1/status`` and ``gastwin/v1/heartbeat``.

The master publishes, **retained** (QoS 1), its fleet and task summary on ``STATUS_TOPIC``
every ``status_every_s`` wall seconds (``--status-every-s``, 2 by default; 0: off), so that a
dashboard or SCADA that subscribes at any moment gets the latest at once
(``mosquitto_sub -t gastwin/v1/status -C 1``), and a final one when it stops (``"final":
true``). Wall seconds, not simulated: its readers live in wall time. The payload (JSON)::

    {"v": 1, "seq": 12, "timestamp": "...Z", "t_s": 3600.0, "speed": 1.0, "final": false,
     "summary": {"generated": 40, "completed": 31, "dropped": 0, "open": 9, "queue": [..]},
     "agvs": [{"serial": "agv0", "state": "travelling", "task": 17, "battery_pct": 81.5,
               "report_age_s": 0.4, "fault": ""}, ...],
     "agvs_omitted": 0,
     "tasks": [{"id": 17, "kind": "alarm", "point": 3, "priority": 3, "state": "assigned",
                "robot": 0, "age_s": 42.0, "deadline_in_s": 558.0}, ...],
     "tasks_omitted": 0}

``state`` is one of the plant's robot statuses (``idle``, ``travelling``, ``inspecting``,
``to_dock``, ``charging``, ``failed``) or ``offline`` (never reported); ``report_age_s`` and the
task times are simulated seconds (``speed`` converts). The tasks are listed alarms first, then
by priority and id; the payload is bounded by ``max_bytes`` (64 KiB by default): the tasks
that do not fit, then the AGVs, are left out and counted in ``tasks_omitted`` and
``agvs_omitted``. An AGV takes about 100 bytes, an open task about 125: 100 AGVs and 518
open tasks are 74 KB unbounded, and 448 of the tasks fit in 64 KiB
(``tests/desim/fleet/test_status.py`` measures it).

The heartbeat (``HEARTBEAT_TOPIC``, retained, QoS 1) is a small message every ``heartbeat_s``
wall seconds (``--heartbeat-s``, 1 by default; 0: off) with ``"alive": true``; the master's
last will puts ``"alive": false, "reason": "connection lost"`` there, and a stop ``"reason":
"stopped"``, so a reader tells a master that died from one that is busy or slow by the
retained message's ``alive`` and ``timestamp``.
"""

from __future__ import annotations

import json
import time
from typing import TYPE_CHECKING, Any

from desim.fleet.messages import iso_timestamp
from desim.records import Status, TaskState

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = [
    "HEARTBEAT_TOPIC",
    "STATUS_TOPIC",
    "StatusPublisher",
    "agv_state",
    "heartbeat_payload",
    "status_payload",
]

#: the master's fleet and task summary (JSON, retained)
STATUS_TOPIC = "gastwin/v1/status"
#: the master's heartbeat (JSON, retained; its last will says it is gone)
HEARTBEAT_TOPIC = "gastwin/v1/heartbeat"
#: the status payload's bound (bytes)
STATUS_MAX_BYTES = 64 * 1024


def agv_state(core: MasterCore, a: AgvTwin) -> str:
    """What an AGV does, as the plant's robot status (``offline``: it never reported)."""
    if not a.seen:
        return "offline"
    if a.fault or a.fatal:
        return Status.FAILED.value
    if a.charging:
        return Status.CHARGING.value
    if a.order_kind == "charge":
        return Status.TO_DOCK.value
    if a.order_kind == "task":
        task = core.tasks.get(a.task) if a.task is not None else None
        if task is not None and task.state is TaskState.IN_SERVICE:
            return Status.INSPECTING.value
        return Status.TRAVELLING.value
    return Status.IDLE.value


def _r(v: float | None, nd: int = 1) -> float | None:
    if v is None or v != v or v in (float("inf"), float("-inf")):
        return None
    return round(float(v), nd)


def status_payload(
    core: MasterCore, seq: int = 0, final: bool = False, max_bytes: int = STATUS_MAX_BYTES
) -> bytes:
    """The status message now (JSON bytes, at most ``max_bytes``; see the module)."""
    now = core.now
    cap = core.scenario.robots.battery_wh
    agvs = [
        {
            "serial": a.serial,
            "state": agv_state(core, a),
            "task": a.task,
            "battery_pct": _r(100.0 * a.battery_wh / cap),
            "report_age_s": _r(now - a.t_state) if a.seen else None,
            "fault": a.fault,
        }
        for a in core.agvs
    ]
    open_ = sorted(core.tasks.values(), key=lambda t: (not t.emergent, -t.priority, t.id))
    tasks = [
        {
            "id": t.id,
            "kind": t.kind,
            "point": t.point,
            "priority": t.priority,
            "state": t.state.value,
            "robot": t.robot,
            "age_s": _r(now - t.arrival_t),
            "deadline_in_s": None if t.deadline_t is None else _r(t.deadline_t - now),
        }
        for t in open_
    ]
    head = {
        "v": 1,
        "seq": seq,
        "timestamp": iso_timestamp(core.clock.wall(now)),
        "t_s": round(now, 3),
        "speed": core.clock.speed,
        "final": final,
        "summary": {
            "generated": core.counts["generated"],
            "completed": len(core.completed),
            "dropped": len(core.dropped),
            "open": len(core.tasks),
            "queue": list(core.queue.lengths()),
        },
    }

    # each item encoded once; a payload of the first n of each is then a join (the bound's
    # bisection below costs string joins, not encodings)
    sep = (",", ":")
    agv_js = [json.dumps(a, separators=sep) for a in agvs]
    task_js = [json.dumps(t, separators=sep) for t in tasks]
    head_js = json.dumps(head, separators=sep)[:-1]

    def encode(n_agvs: int, n_tasks: int) -> bytes:
        return (
            f'{head_js},"agvs":[{",".join(agv_js[:n_agvs])}],"agvs_omitted":'
            f'{len(agvs) - n_agvs},"tasks":[{",".join(task_js[:n_tasks])}],"tasks_omitted":'
            f"{len(tasks) - n_tasks}}}"
        ).encode()

    out = encode(len(agvs), len(tasks))
    if len(out) <= max_bytes:
        return out
    # the most tasks that fit (bisection on the count), then, if the AGVs alone do not, AGVs
    n_agvs = len(agvs)
    if len(encode(n_agvs, 0)) > max_bytes:
        lo, hi = 0, n_agvs
        while lo < hi:
            mid = (lo + hi + 1) // 2
            lo, hi = (mid, hi) if len(encode(mid, 0)) <= max_bytes else (lo, mid - 1)
        return encode(lo, 0)
    lo, hi = 0, len(tasks)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if len(encode(n_agvs, mid)) <= max_bytes else (lo, mid - 1)
    return encode(n_agvs, lo)


def heartbeat_payload(
    core: MasterCore | None, seq: int, alive: bool, reason: str = "", uptime_s: float = 0.0
) -> bytes:
    """The heartbeat message (JSON bytes)."""
    body: dict[str, Any] = {"v": 1, "seq": seq, "alive": alive, "timestamp": iso_timestamp()}
    if core is not None:
        body["t_s"] = round(core.now, 3)
    if alive:
        body["uptime_s"] = round(uptime_s, 3)
    if reason:
        body["reason"] = reason
    return json.dumps(body, separators=(",", ":")).encode()


class StatusPublisher:
    """When to publish the status and the heartbeat (wall seconds, ``time.monotonic``):
    :meth:`due` gives the (topic, payload) pairs due now, :meth:`final` those of a stop,
    :meth:`will` the heartbeat's last will. Every message it gives is retained, QoS 1."""

    def __init__(
        self,
        core: MasterCore,
        every_s: float = 2.0,
        heartbeat_s: float = 1.0,
        max_bytes: int = STATUS_MAX_BYTES,
    ):
        self.core = core
        self.every_s, self.heartbeat_s, self.max_bytes = every_s, heartbeat_s, max_bytes
        self.started = time.monotonic()
        self._next_status = self._next_beat = -float("inf")
        self.seq = 0
        self.beats = 0
        self.largest = 0  # bytes of the largest status published

    def _status(self, final: bool = False) -> tuple[str, bytes]:
        payload = status_payload(self.core, self.seq, final, self.max_bytes)
        self.seq += 1
        self.largest = max(self.largest, len(payload))
        return STATUS_TOPIC, payload

    def due(self, now_wall: float) -> list[tuple[str, bytes]]:
        """The status and heartbeat messages due at ``now_wall`` (empty when none is)."""
        out = []
        if self.every_s > 0 and now_wall >= self._next_status:
            out.append(self._status())
            self._next_status = now_wall + self.every_s
        if self.heartbeat_s > 0 and now_wall >= self._next_beat:
            beat = heartbeat_payload(self.core, self.beats, True, uptime_s=now_wall - self.started)
            self.beats += 1
            out.append((HEARTBEAT_TOPIC, beat))
            self._next_beat = now_wall + self.heartbeat_s
        return out

    def final(self) -> list[tuple[str, bytes]]:
        """The last status and a stopped heartbeat, published when the master stops."""
        out = []
        if self.every_s > 0:
            out.append(self._status(final=True))
        if self.heartbeat_s > 0:
            out.append(
                (HEARTBEAT_TOPIC, heartbeat_payload(self.core, self.beats, False, "stopped"))
            )
        return out

    def will(self) -> tuple[str, bytes] | None:
        """The heartbeat's last will (not alive, connection lost), None without a heartbeat."""
        if self.heartbeat_s <= 0:
            return None
        body = {"v": 1, "alive": False, "reason": "connection lost"}  # no time: it is sent later
        return HEARTBEAT_TOPIC, json.dumps(body, separators=(",", ":")).encode()
