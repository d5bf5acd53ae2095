"""Message checks of the master: what comes off the bus is parsed, checked and deduplicated
before the twin sees it.

A mixin of :class:`desim.fleet.master.MasterCore`. :meth:`~Checks.receive` takes one message
(topic, raw payload): the topic names a known AGV of this fleet (or one ``--discover`` admits),
the payload parses and passes the model (``validate_incoming``: the official schema too), its
header names the topic's vehicle and its position the fleet's map (identity, issue 28), the
positions go from the AGVs' map frame into the station's, the values are plausible, and the
header is fresh (per AGV and topic: duplicates and messages out of order are ignored, messages
from the future rejected). The twin believes an action's status only for an action the master
sent that AGV (:meth:`~Checks._action_refused`). What passes goes to the fleet's twin
(:mod:`desim.fleet.twin`) or, for alarms, to dispatch (:mod:`desim.fleet.dispatch`); every
message that does not is counted under ``rejected`` or ``ignored``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from desim.fleet.common import ALARM_TOPIC, Outgoing
from desim.fleet.intake import INTAKE_TOPIC
from desim.fleet.messages import VERSION, Connection, State, Visualization, parse, parse_timestamp
from desim.fleet.versions import VERSIONS, interface, interfaces, version_of_header

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["Checks"]

log = logging.getLogger("desim.fleet")


class Checks:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: the checks of incoming messages."""

    def _receive(
        self: MasterCore, topic_: str, payload: bytes, wall: float | None = None
    ) -> list[Outgoing]:
        """Handle one message from the bus; never raises for bad input (it is counted)."""
        self.counts["received"] += 1
        self._topic = topic_
        if len(payload) > self.max_message_bytes:  # before any parsing
            return self._reject("oversized")
        if topic_ == ALARM_TOPIC:
            try:
                data = json.loads(payload)
            except (ValueError, UnicodeDecodeError, RecursionError):
                return self._reject("not_json")
            return self._on_alarm(data)
        parts = topic_.split("/")
        if len(parts) != 5 or "/".join(parts[:2]) not in self._interfaces:
            return self._reject("unknown_topic")
        _, _, manufacturer, serial, sub = parts
        agv = self._by_key.get((manufacturer, serial))
        if agv is None:
            if self.discover and sub in ("connection", "state", "factsheet"):
                return self._discover(manufacturer, serial, sub, payload)
            return self._refuse("unknown_agv", f"{manufacturer}/{serial}")
        version = self.vda_version(agv)
        if version != VERSION and "/".join(parts[:2]) != interface(version):
            return self._reject("version_mismatch")  # e.g. a 3.0 AGV's state on uagv/v2
        data = payload
        if sub == "state":
            msg = self._parse(State, data, sub, version)
            if msg is None:
                return []
            if not self._same_vehicle(agv, msg):
                return []
            p = msg.agvPosition
            if p is not None and p.mapId != self.map_id:
                return self._refuse("wrong_map", agv.serial, f"mapId {p.mapId[:40]!r}")
            if self.frame is not None:
                self._to_station(msg)
            if not self._plausible(msg):
                return self._reject("implausible")
            refused = self._on_map(agv, msg)
            if refused:
                return self._reject(refused)
            if not self._fresh(agv, sub, msg.headerId, msg.timestamp):
                return []
            return self._on_state(agv, msg, wall) + self._zones_upkeep(agv, msg)
        if sub == "connection":
            msg = self._parse(Connection, data, sub, version)
            if msg is None:
                return []
            if not self._same_vehicle(agv, msg):
                return []
            if msg.connectionState == "CONNECTIONBROKEN":
                # the last will was registered (header and all) before the ONLINE that
                # followed it, so only an exact repeat of it is a duplicate
                key = (agv.serial, msg.headerId, msg.timestamp)
                if key in self._wills:
                    self.ignored["duplicate"] += 1
                    return []
                self._wills.add(key)
            elif not self._fresh(agv, sub, msg.headerId, msg.timestamp):
                return []
            return self._on_connection(agv, msg)
        if sub == "factsheet":
            return self._on_factsheet(agv, data)
        if sub == "visualization":
            return self._on_visualization(agv, data)
        if sub in ("order", "instantActions", "zoneSet", "responses"):
            self.ignored["not_for_master"] += 1
            return []
        return self._reject("unknown_topic")

    # ------------------------------------------------------------------ identity (issue 28)
    def subscriptions(self: MasterCore) -> list[tuple[str, int]]:
        """The topics (and QoS) the master reads: its AGVs' state, connection, factsheet and
        visualization (one filter per manufacturer; ``--discover``: every manufacturer's),
        alarms and the task intake."""
        if self.discover:
            makers = ["+"]
        else:
            makers = sorted({a.manufacturer for a in self.agvs if not a.vacant})
        # uagv/v2, and uagv/v3 where a 3.0 AGV is in the fleet (--discover: every version's)
        prefixes = interfaces(VERSIONS) if self.discover else self.topic_prefixes()
        subs = []
        for prefix in prefixes:
            for m in makers:
                subs += [(f"{prefix}/{m}/+/state", 0), (f"{prefix}/{m}/+/connection", 1)]
                subs += [(f"{prefix}/{m}/+/factsheet", 0), (f"{prefix}/{m}/+/visualization", 0)]
        return [*subs, (ALARM_TOPIC, 1), (INTAKE_TOPIC, 1)]

    def _refuse(self: MasterCore, why: str, who: str, detail: str = "") -> list[Outgoing]:
        """Count a message refused for who sent it (``rejected[why]``) and log it: the first
        of each cause at once, then at most one line per cause every ``log_every_s`` wall
        seconds, with how many more came meanwhile (a flood of forgeries cannot flood the
        log)."""
        self.rejected[why] += 1
        self._log_refusal(why, who, detail)
        return []

    def _log_refusal(self: MasterCore, why: str, who: str, detail: str = "") -> None:
        now = time.monotonic()
        last = self._refusal_log.get(why)
        if last is not None and now < last[0] + self.log_every_s:
            self._refusal_log[why] = (last[0], last[1] + 1)
            return
        more = f"; {last[1]} more since the last line" if last is not None and last[1] else ""
        self._refusal_log[why] = (now, 0)
        log.warning("%s: %s (refused%s%s)", who[:80], why, f": {detail}" if detail else "", more)

    def _same_vehicle(self: MasterCore, agv: AgvTwin, msg: State | Connection) -> bool:
        """The header names the vehicle of the topic (a state published on another AGV's
        topic, or under another name, is refused: ``header_mismatch``)."""
        if msg.manufacturer == agv.manufacturer and msg.serialNumber == agv.serial:
            return True
        self._refuse(
            "header_mismatch",
            agv.serial,
            f"header names {msg.manufacturer[:40]}/{msg.serialNumber[:40]}",
        )
        return False

    def _to_station(self: MasterCore, msg: State | Visualization) -> None:
        """The positions of a state or a visualization (the AGV's, and a state's nodes') from
        the AGVs' map frame into the station's."""
        frame = self.frame
        assert frame is not None
        p = msg.agvPosition
        if p is not None:
            p.x, p.y = frame.to_station(p.x, p.y)
            p.theta = frame.theta_to_station(p.theta)
        for n in getattr(msg, "nodeStates", ()):
            q = n.nodePosition
            if q is not None:
                q.x, q.y = frame.to_station(q.x, q.y)
                if q.theta is not None:
                    q.theta = frame.theta_to_station(q.theta)

    def _action_refused(
        self: MasterCore, agv: AgvTwin, msg: State, action_id: str, status: str
    ) -> str:
        """Why a status change of ``action_id`` in ``msg`` is not believed ("" if it is): an
        action the master never sent this AGV (``action_not_sent``), one of an order the
        state does not name as the one the AGV runs (``action_not_running``), or one started
        or FINISHED at a node of the current order that the AGV has not reached yet
        (``action_node_not_reached``: its lastNodeSequenceId is before that node; VDA 5050
        starts a node's actions when the node is reached, a cancel may fail them anywhere)."""
        if action_id in agv.instant_sent:
            return ""
        owner = self._action_owner.get(action_id)
        if owner is None or owner[1] != agv.serial:
            return "action_not_sent"
        if msg.orderId != owner[0]:
            return "action_not_running"
        order = agv.order
        if status in ("WAITING", "FAILED") or order is None or order.orderId != owner[0]:
            return ""
        for n in order.nodes:
            if any(x.actionId == action_id for x in n.actions):
                if msg.lastNodeSequenceId < n.sequenceId:
                    return "action_node_not_reached"
                break
        return ""

    def _discover(
        self: MasterCore, manufacturer: str, serial: str, sub: str, payload: bytes
    ) -> list[Outgoing]:
        """An AGV the master does not know yet (``--discover``): admitted into a free slot
        when it says ONLINE on its connection topic (the header naming it), its manufacturer
        is one the fleet file's [discover] allows and its serial number is not taken."""
        who = f"{manufacturer}/{serial}"
        assert self.fleet is not None
        if manufacturer not in self.fleet.discover.manufacturers:
            return self._refuse("unknown_agv", who)
        if sub != "connection":
            return self._refuse("not_admitted", who, f"{sub} before its ONLINE")
        # the version it speaks: its header's, which must be of its topic's prefix
        try:
            header = json.loads(payload)
        except (ValueError, UnicodeDecodeError, RecursionError):
            return self._reject("not_json")
        version = version_of_header(header.get("version") if isinstance(header, dict) else None)
        if version is None or interface(version) != "/".join(self._topic.split("/")[:2]):
            return self._refuse("version_mismatch", who, "header version vs topic prefix")
        msg = self._parse(Connection, payload, sub, version)
        if msg is None:
            return []
        if msg.manufacturer != manufacturer or msg.serialNumber != serial:
            return self._refuse(
                "header_mismatch", who, f"header names {msg.manufacturer}/{msg.serialNumber}"
            )
        if msg.connectionState != "ONLINE":
            return self._refuse("not_admitted", who, f"{msg.connectionState} before its ONLINE")
        if serial in self._by_serial:
            return self._refuse("discover_serial_taken", who)
        slot = next((a for a in self.agvs if a.vacant), None)
        if slot is None:
            return self._refuse("discover_full", who, "no --discover-max slot left")
        self._admit(slot, manufacturer, serial, version)
        log.info("%s: discovered (VDA 5050 %s), robot %d of the plant", who, version, slot.index)
        if not self._fresh(slot, sub, msg.headerId, msg.timestamp):
            return []
        return self._on_connection(slot, msg)

    def _admit(
        self: MasterCore, slot: AgvTwin, manufacturer: str, serial: str, version: str = VERSION
    ) -> None:
        """``slot`` becomes the AGV ``manufacturer/serial`` speaking VDA 5050 ``version`` (also
        on restore from the store)."""
        slot.vacant = False
        if version != VERSION:
            self.versions[serial] = version
        slot.manufacturer, slot.serial = manufacturer, serial
        self._by_serial[serial] = slot
        self._by_key[slot.key] = slot
        self.counts["discovered"] += 1

    def _reject(self: MasterCore, why: str) -> list[Outgoing]:
        """Count a refused message (``-v``: one line naming the topic's AGV and why)."""
        self.rejected[why] += 1
        if log.isEnabledFor(logging.INFO):
            parts = self._topic.split("/")
            who = parts[3] if len(parts) == 5 else self._topic[:80]
            log.info("%s: %s (message refused)", who, why)
        return []

    def _parse(
        self: MasterCore, model: type[BaseModel], payload: bytes, sub: str, version: str = VERSION
    ) -> Any:
        """The message of ``payload`` (pydantic parses the JSON itself, the fast path), or
        None, counted as not JSON or failing the model (``validate_incoming``: the official
        schema of the AGV's VDA 5050 ``version`` too). A message whose header names another
        version than the AGV's is refused as ``version_mismatch``."""
        try:
            if version != VERSION or self.validate_incoming:
                data = json.loads(payload)
                if not isinstance(data, dict):
                    self._reject("schema")
                    return None
                found = version_of_header(data.get("version"))
                if found is not None and found != version:
                    self._reject("version_mismatch")
                    return None
                if self.validate_incoming:
                    from desim.fleet.schema import schema_errors

                    if schema_errors(sub, data, version):
                        self._reject("schema")
                        return None
                return parse(model, data, version)
            msg = model.model_validate_json(payload)
            found = version_of_header(getattr(msg, "version", None))
            if found is not None and found != VERSION:
                self._reject("version_mismatch")
                return None
            return msg
        except ValidationError as err:
            kinds = {e["type"] for e in err.errors()}
            self._reject("not_json" if "json_invalid" in kinds else "schema")
            return None
        except (UnicodeDecodeError, RecursionError):
            self._reject("not_json")
            return None
        except (TypeError, ValueError, OverflowError):
            self._reject("schema")
            return None

    def _plausible(self: MasterCore, msg: State) -> bool:
        b = msg.batteryState.batteryCharge
        if not (math.isfinite(b) and -1.0 <= b <= 101.0):
            return False
        p = msg.agvPosition
        if p is None:
            return True
        grid = self.station.grid
        h, w = grid.passable.shape
        span = 10.0 * grid.cell_m * max(h, w)
        return all(math.isfinite(v) and abs(v) < span for v in (p.x, p.y, p.theta))

    def _on_map(self: MasterCore, agv: AgvTwin, msg: State | Visualization) -> str:
        """Whether the reported position lies on the station's free cells: "" if it does (a
        position within ``position_tol_m`` of a free cell is moved onto that cell, counted as
        ``position_snapped``), else why not (``position_off_map``, ``position_blocked``): the
        state is refused and the AGV is not dispatched until it reports a plausible one."""
        p = msg.agvPosition
        if p is None:
            return ""
        grid = self.station.grid
        cm, h, w = grid.cell_m, grid.height, grid.width
        r, c = grid.cell_at_xy(p.x, p.y)
        if 0 <= r < h and 0 <= c < w and grid.passable[r, c]:
            return ""
        tol = self.position_tol_m
        reach = int(math.ceil(tol / cm)) + 1
        best: tuple[float, float, float] | None = None
        for rr in range(max(r - reach, 0), min(r + reach + 1, h)):
            for cc in range(max(c - reach, 0), min(c + reach + 1, w)):
                if not grid.passable[rr, cc]:
                    continue
                eps = 1e-6 * cm  # inside the cell, not on its border
                x = min(max(p.x, cc * cm + eps), (cc + 1) * cm - eps)
                y = min(max(p.y, rr * cm + eps), (rr + 1) * cm - eps)
                d = math.hypot(x - p.x, y - p.y)
                if d <= tol and (best is None or d < best[0]):
                    best = (d, x, y)
        if best is not None:
            self.counts["position_snapped"] += 1
            p.x, p.y = best[1], best[2]
            return ""
        why = "position_off_map" if not (0 <= r < h and 0 <= c < w) else "position_blocked"
        if agv.position_ok:
            log.info("%s: not dispatched until its position is plausible", agv.serial)
        agv.position_ok = False
        return why

    def _fresh(self: MasterCore, agv: AgvTwin, sub: str, header_id: int, stamp: str) -> bool:
        """Dedup and ordering per AGV and topic (counted when ignored): the last headerId
        again is a duplicate; a timestamp before the last one, or the same timestamp with a
        lower headerId, is out of order. Time decides otherwise, so that one bogus message
        with a huge headerId cannot shadow the AGV's true reports."""
        try:
            t = self.clock.at(parse_timestamp(stamp))
        except (ValueError, OverflowError, TypeError):
            self._reject("bad_timestamp")
            return False
        if not math.isfinite(t):
            self._reject("bad_timestamp")
            return False
        if t > self.now + max(self.stale_s, 10.0 * self.clock.speed):
            # from the future: accepting it would make every true message after it look late
            self._reject("future_timestamp")
            return False
        last = self._last_header.get((agv.serial, sub))
        if last is not None:
            if header_id == last[0] and t <= last[1]:
                self.ignored["duplicate"] += 1
                return False
            if t < last[1] or (t == last[1] and header_id < last[0]):
                self.ignored["out_of_order"] += 1
                return False
            if header_id <= last[0]:
                # newer but numbered lower: the AGV counts again (a restart), or the higher
                # number came from a bogus message; either way time decides
                self.counts["header_resets"] += 1
        self._last_header[(agv.serial, sub)] = (header_id, t)
        return True
