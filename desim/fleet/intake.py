"""The task intake: one-off tasks and alarms from the station's systems on ``gastwin/v1/tasks``.

A mixin of :class:`desim.fleet.master.MasterCore`. A request is JSON::

    {"id": "scada-0042", "client": "scada", "kind": "alarm", "point": 3,
     "priority": 3, "deadline_s": 600, "service_s": 240}

``id`` (chosen by the client, 1-128 characters), ``client`` (an MQTT topic level: the
client's broker account, so that a broker ACL ``pattern read gastwin/v1/tasks/reply/%u`` lets
each client read only its own answers), ``kind`` (``"alarm"`` or a routine task kind of the
scenario that the point needs) and ``point`` are required; ``priority`` (routine: 1..K; an
alarm always has K), ``deadline_s`` (after acceptance; an alarm's default is the scenario's) and
``service_s`` are optional. No other field is allowed.

The answer goes to ``gastwin/v1/tasks/reply/{client}`` (QoS 1, not retained): a fixed pattern,
not a ``reply_to`` of the client's choosing, so that nobody can make the master publish on
another topic. Accepted: ``{"id": ..., "status": "accepted", "task": 17}``; refused:
``{"id": ..., "status": "refused", "code": "unknown_point", "reason": "..."}``. A request
whose client cannot be read (not JSON, too large, no valid ``client``) is answered on
``gastwin/v1/tasks/reply`` with the ``id`` where it could be read.

A repeated ``(client, id)`` that was accepted is the same task: the same answer again (with
``"duplicate": true``), no second task; the map from ids to tasks is in the store, committed
with the task before the answer is published, so this holds across a master restart. A refused
request creates nothing and is answered afresh if it comes again. Each refusal is counted
(``rejected["intake_<code>"]``), logged (``-v``) and never raises out of ``receive``.
"""

from __future__ import annotations

import json
import logging
import re
from typing import TYPE_CHECKING, Any

from desim.fleet.common import Outgoing

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore

__all__ = ["INTAKE_MAX_BYTES", "INTAKE_TOPIC", "Intake", "REPLY_PREFIX", "reply_topic"]

log = logging.getLogger("desim.fleet")

#: where the station's systems publish one-off tasks and alarms (JSON, see the module)
INTAKE_TOPIC = "gastwin/v1/tasks"
#: the master answers a client on ``REPLY_PREFIX/{client}`` (an unreadable client: the prefix)
REPLY_PREFIX = "gastwin/v1/tasks/reply"
#: a request larger than this is refused unparsed (a task is a few hundred bytes)
INTAKE_MAX_BYTES = 4096

_LEVEL = re.compile(r"^[A-Za-z0-9._:-]{1,64}$")
_FIELDS = frozenset({"id", "client", "kind", "point", "priority", "deadline_s", "service_s"})


def reply_topic(client: str | None) -> str:
    """The topic a client's answers go to."""
    return f"{REPLY_PREFIX}/{client}" if client else REPLY_PREFIX


class _Refused(Exception):
    def __init__(self, code: str, reason: str):
        super().__init__(reason)
        self.code, self.reason = code, reason


def _number(data: dict, name: str, low: float, high: float) -> float | None:
    v = data.get(name)
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, int | float) or not low < v < high:
        raise _Refused("bad_field", f"{name}: must be a number in ({low:g}, {high:g}), got {v!r}")
    return float(v)


class Intake:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: the task intake topic."""

    def _on_intake(self: MasterCore, payload: bytes) -> list[Outgoing]:
        """Answer one request (accepted, or refused with the reason); never raises."""
        self.counts["intake_requests"] += 1
        client: str | None = None
        rid: str | None = None
        try:
            if len(payload) > INTAKE_MAX_BYTES:
                raise _Refused(
                    "oversized", f"{len(payload)} bytes, at most {INTAKE_MAX_BYTES} are read"
                )
            try:
                data = json.loads(payload)
            except (ValueError, UnicodeDecodeError, RecursionError):
                raise _Refused("not_json", "not a JSON document") from None
            if not isinstance(data, dict):
                raise _Refused("not_json", "not a JSON object")
            if isinstance(data.get("id"), str) and 1 <= len(data["id"]) <= 128:
                rid = data["id"]
            c = data.get("client")
            if isinstance(c, str) and _LEVEL.match(c):
                client = c
            else:
                raise _Refused(
                    "bad_client", "client: required, 1-64 of letters, digits and . _ : -"
                )
            if rid is None:
                raise _Refused("bad_id", "id: required, a string of 1-128 characters")
            key = f"{client}/{rid}"
            known = self._intake_ids.get(key)
            if known is not None:
                self.ignored["intake_duplicate"] += 1
                return [self._intake_answer(client, {**known, "duplicate": True})]
            answer = self._intake_task(data, rid)
        except _Refused as r:
            self.rejected[f"intake_{r.code}"] += 1
            log.info("intake: %s from %s: %s (refused)", rid, client or "?", r.reason)
            answer = {"id": rid, "status": "refused", "code": r.code, "reason": r.reason}
            return [self._intake_answer(client, answer)]
        self._intake_ids[key] = answer
        self._intake_out.append((key, answer["task"], json.dumps(answer, sort_keys=True)))
        self.counts["intake_accepted"] += 1
        return [self._intake_answer(client, answer)]

    def _intake_answer(self: MasterCore, client: str | None, answer: dict) -> Outgoing:
        return Outgoing(reply_topic(client), json.dumps(answer).encode(), "intake_reply")

    def _intake_task(self: MasterCore, data: dict[str, Any], rid: str) -> dict[str, Any]:
        """The task a valid request makes (added to the queue), or :class:`_Refused`."""
        unknown = sorted(set(data) - _FIELDS)
        if unknown:
            raise _Refused("bad_field", f"{unknown[0]}: unknown field")
        tasks = self.scenario.tasks
        point = data.get("point")
        if not isinstance(point, int) or isinstance(point, bool):
            raise _Refused("bad_point", f"point: required, an integer, got {point!r}")
        n = len(self.station.points)
        if not 0 <= point < n:
            raise _Refused("unknown_point", f"point {point}: no such inspection point (0..{n - 1})")
        kind = data.get("kind")
        if not isinstance(kind, str):
            raise _Refused(
                "unknown_kind", f"kind: required, 'alarm' or one of {sorted(tasks.kinds)}"
            )
        priority = data.get("priority")
        if priority is not None and (isinstance(priority, bool) or not isinstance(priority, int)):
            raise _Refused("bad_field", f"priority: an integer, got {priority!r}")
        deadline = _number(data, "deadline_s", 0.0, 1e9)
        service = _number(data, "service_s", 0.0, 604_800.0)
        if kind == "alarm":
            if priority is not None and priority != tasks.levels:
                raise _Refused(
                    "bad_field", f"priority: an alarm has the top priority {tasks.levels}"
                )
            spec = tasks.emergent
            deadline = spec.deadline_s if deadline is None else deadline
            task = self._add_task(
                point,
                "alarm",
                tasks.levels,
                spec.service_s if service is None else service,
                spec.inspect_wh,
                self.now + deadline,
                True,
            )
            self.counts["alarms"] += 1
        else:
            kspec = tasks.kinds.get(kind)
            if kspec is None:
                raise _Refused(
                    "unknown_kind",
                    f"kind '{kind}': not 'alarm' nor one of {sorted(tasks.kinds)}",
                )
            kinds = self.station.points[point].task_kinds
            if kind not in kinds:
                raise _Refused(
                    "unknown_kind",
                    f"kind '{kind}': point {point} needs none (its kinds: {', '.join(kinds)})",
                )
            if priority is not None and not 1 <= priority <= tasks.levels:
                raise _Refused("bad_field", f"priority: {priority} is not in 1..{tasks.levels}")
            if deadline is None and tasks.routine_deadline_s is not None:
                deadline = tasks.routine_deadline_s
            task = self._add_task(
                point,
                kind,
                kspec.priority if priority is None else priority,
                kspec.service_s if service is None else service,
                kspec.inspect_wh,
                None if deadline is None else self.now + deadline,
                False,
            )
        log.info("intake: %s accepted as task %d (%s at point %d)", rid, task.id, kind, point)
        return {"id": rid, "status": "accepted", "task": task.id}
