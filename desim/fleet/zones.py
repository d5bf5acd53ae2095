"""Zones (VDA 5050 3.0 section 6.4): the station's restricted areas as a ``zoneSet``, the check
that no path the master sends enters one, and the 3.0 request/response answers.

The station's no-go hazard zone (layout ``x`` cells) is the restricted area of a gastwin
layout: physically free ground a robot must not enter (equipment, buildings and the fence are
obstacles, on the AGVs' own maps). :func:`blocked_rectangles` covers the ``x`` cells exactly
with few axis-aligned rectangles; :func:`zone_set` makes them the ``BLOCKED`` zones of one zone
set on the station's map (vertices in map coordinates, metres; its ``zoneSetId`` names its
content, since a zone set's content must never change under one id).

:class:`Zones` (a mixin of :class:`~desim.fleet.master.MasterCore`) checks every order's path
against the zones before it is sent, for every AGV whatever its version (:meth:`Zones._zone_guard`:
the grid planner already treats ``x`` cells as blocked and never cuts a corner, so this is a
guard, counted if it ever fires), and keeps each 3.0 AGV's zone set in place: it sends the zone
set on the ``zoneSet`` topic until the AGV lists it, then ``enableZoneSet`` until the AGV reports
it ``ENABLED``. It answers the AGV's requests (``zoneRequests``, ``edgeRequests``) on the
``responses`` topic: gastwin defines no ``RELEASE`` or ``COORDINATED_REPLANNING`` zone and sends
no corridor, so every request is ``REJECTED`` (once per request id, again after ``resend_s`` if
the AGV still shows it ``REQUESTED``).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections import Counter
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from desim.fleet.common import MAP_ID, Outgoing, topic
from desim.fleet.messages import (
    Action,
    ActionParameter,
    Error,
    InstantActions,
    Order,
    State,
    ZoneSetState,
    dump,
)
from desim.fleet.versions import major

if TYPE_CHECKING:
    from desim.fleet.emulator import EmulatedAgv
    from desim.fleet.fleetfile import Frame
    from desim.fleet.twin import AgvTwin
    from desim.station import StationMap

__all__ = [
    "ZoneViolation",
    "Zones",
    "blocked_rectangles",
    "enable_zone_set",
    "order_zone_conflict",
    "path_enters",
    "rectangles_of",
    "segment_enters",
    "take_zone_set",
    "zone_set",
    "zone_set_states",
]

log = logging.getLogger("desim.fleet")

Rect = tuple[float, float, float, float]  # x0, y0, x1, y1 (metres, x0 < x1, y0 < y1)


class ZoneViolation(ValueError):
    """An order's path would enter a restricted zone (the order is not sent)."""


def blocked_rectangles(station: StationMap, chars: str = "x") -> list[Rect]:
    """Rectangles (metres) covering exactly the layout cells drawn with one of ``chars``: runs
    of cells in a row, stacked while the rows below have the same run."""
    rows = station.legend
    cm = station.grid.cell_m
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row
    out: list[Rect] = []
    for r in range(len(rows) + 1):
        runs: set[tuple[int, int]] = set()
        line = rows[r] if r < len(rows) else ""
        c = 0
        while c < len(line):
            if line[c] in chars:
                c0 = c
                while c < len(line) and line[c] in chars:
                    c += 1
                runs.add((c0, c))
            else:
                c += 1
        for span in sorted(set(open_runs) - runs):
            r0 = open_runs.pop(span)
            out.append((span[0] * cm, r0 * cm, span[1] * cm, r * cm))
        for span in runs - set(open_runs):
            open_runs[span] = r
    return sorted(out, key=lambda b: (b[1], b[0]))


def zone_set(station: StationMap, map_id: str = MAP_ID) -> dict:
    """The station's ``zoneSet`` object (the message's ``zoneSet`` field): its no-go cells as
    ``BLOCKED`` zones of map ``map_id``."""
    zones = [
        {
            "zoneId": f"nogo-{i}",
            "zoneType": "BLOCKED",
            "zoneDescriptor": "no-go hazard zone",
            "vertices": [
                {"x": x0, "y": y0},
                {"x": x1, "y": y0},
                {"x": x1, "y": y1},
                {"x": x0, "y": y1},
            ],
        }
        for i, (x0, y0, x1, y1) in enumerate(blocked_rectangles(station))
    ]
    digest = hashlib.sha256(json.dumps([map_id, zones], sort_keys=True).encode()).hexdigest()
    return {
        "mapId": map_id,
        "zoneSetId": f"{map_id}-nogo-{digest[:12]}",
        "zoneSetDescriptor": "gastwin: the station's no-go hazard zones",
        "zones": zones,
    }


def _in_frame(zs: dict, frame: Frame) -> dict:
    """The zone set with its vertices in the AGVs' map frame (a rotated rectangle stays a
    four-vertex polygon; gastwin's emulated AGVs check routes against each zone's bounding box
    in their frame: exact for rotations by multiples of 90 degrees, conservative otherwise)."""
    zones = []
    for z in zs["zones"]:
        vertices = []
        for v in z["vertices"]:
            x, y = frame.to_agv(v["x"], v["y"])
            vertices.append({"x": x, "y": y})
        zones.append({**z, "vertices": vertices})
    digest = hashlib.sha256(json.dumps([zs["mapId"], zones], sort_keys=True).encode()).hexdigest()
    return {**zs, "zoneSetId": f"{zs['mapId']}-nogo-{digest[:12]}", "zones": zones}


def rectangles_of(zones: Iterable[dict], types: Sequence[str] = ("BLOCKED",)) -> list[Rect]:
    """The bounding rectangles of the zones of ``types`` (gastwin's zones are rectangles)."""
    out = []
    for z in zones:
        if z.get("zoneType") in types:
            xs = [float(v["x"]) for v in z["vertices"]]
            ys = [float(v["y"]) for v in z["vertices"]]
            out.append((min(xs), min(ys), max(xs), max(ys)))
    return out


def segment_enters(p: Sequence[float], q: Sequence[float], rect: Rect, eps: float = 1e-9) -> bool:
    """Whether segment ``p``-``q`` meets the closed rectangle (its border included, less
    ``eps``): Liang-Barsky clipping. A diagonal through a zone's corner point counts."""
    x0, y0, x1, y1 = rect[0] - eps, rect[1] - eps, rect[2] + eps, rect[3] + eps
    px, py = float(p[0]), float(p[1])
    dx, dy = float(q[0]) - px, float(q[1]) - py
    t0, t1 = 0.0, 1.0
    for num, den in ((px - x0, -dx), (x1 - px, dx), (py - y0, -dy), (y1 - py, dy)):
        if den == 0.0:
            if num < 0.0:
                return False
        else:
            t = num / den
            if den < 0.0:
                t0 = max(t0, t)
            else:
                t1 = min(t1, t)
            if t0 > t1:
                return False
    return True


def path_enters(waypoints: np.ndarray | Sequence, rects: Sequence[Rect]) -> int | None:
    """The index of the first rectangle a polyline meets, or None."""
    wp = np.asarray(waypoints, dtype=float)
    if not rects or len(wp) == 0:
        return None
    for k in range(max(len(wp) - 1, 1)):
        p = wp[k]
        q = wp[k + 1] if len(wp) > 1 else wp[k]
        for i, rect in enumerate(rects):
            if segment_enters(p, q, rect):
                return i
    return None


class Zones:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: the zone set and the paths' guard.

    (Its methods type ``self`` as this class, with what they use of the master declared
    below: mypy cannot check a ``self: MasterCore`` here, the class coming last in its MRO.)"""

    station: StationMap
    counts: Counter[str]
    now: float
    resend_s: float
    manufacturer: str
    zone_set: dict
    map_id: str
    frame: Frame | None
    _zone_rects: list[Rect]
    _zone_sent: dict[str, tuple[str, float]]
    _answered: dict[tuple[str, str], float]
    if TYPE_CHECKING:

        def vda_version(self, agv: AgvTwin) -> str: ...
        def _header(self, agv: AgvTwin, sub: str) -> dict: ...

    def _zone_init(self) -> None:
        # the guard works in the station's frame; the AGVs get the zone set in theirs (a fleet
        # file's mapId and frame: vertices through Frame.to_agv)
        station_set = zone_set(self.station, self.map_id)
        self._zone_rects = rectangles_of(station_set["zones"])
        self.zone_set = station_set if self.frame is None else _in_frame(station_set, self.frame)
        self._zone_sent = {}  # serial -> (what was sent, when)
        self._answered = {}  # (serial, requestId) -> when answered

    def _zone_guard(self, agv: AgvTwin, waypoints: np.ndarray) -> None:
        """Raise :class:`ZoneViolation` (counted) if a path would enter a zone."""
        hit = path_enters(waypoints, self._zone_rects)
        if hit is not None:
            self.counts["zone_violations"] += 1
            zid = self.zone_set["zones"][hit]["zoneId"]
            raise ZoneViolation(f"{agv.serial}: the path enters zone {zid}")

    def _zones_upkeep(self, agv: AgvTwin, msg: State) -> list[Outgoing]:
        """For a 3.0 AGV: its zone set sent and enabled; its requests answered."""
        version = self.vda_version(agv)
        if major(version) < 3:
            return []
        out: list[Outgoing] = []
        zid = self.zone_set["zoneSetId"] if self.zone_set["zones"] else ""
        status = {
            z.zoneSetId: z.zoneSetStatus for z in msg.zoneSets or () if z.mapId == self.map_id
        }
        want = (
            ""
            if not zid or status.get(zid) == "ENABLED"
            else ("enable" if zid in status else "send")
        )
        last = self._zone_sent.get(agv.serial)
        if want and (last is None or last[0] != want or self.now - last[1] >= self.resend_s):
            self._zone_sent[agv.serial] = (want, self.now)
            if want == "send":
                body = {
                    **self._header(agv, "zoneSet"),
                    "version": version,
                    "zoneSet": self.zone_set,
                }
                payload = json.dumps(body).encode()
                out.append(
                    Outgoing(
                        topic(agv.manufacturer, agv.serial, "zoneSet", version), payload, "zoneSet"
                    )
                )
                self.counts["zone_sets_sent"] += 1
            else:
                self.counts["zone_enables_sent"] += 1
                action = Action(
                    actionType="enableZoneSet",
                    actionId=f"{agv.serial}-zones-{self.counts['zone_enables_sent']}",
                    blockingType="NONE",
                    actionParameters=[ActionParameter(key="zoneSetId", value=zid)],
                )
                agv.instant_sent.add(action.actionId)  # its status is believed (Checks)
                msg_out = InstantActions(**self._header(agv, "instantActions"), actions=[action])
                out.append(
                    Outgoing(
                        topic(agv.manufacturer, agv.serial, "instantActions", version),
                        dump(msg_out, version),
                        "instantActions",
                    )
                )
        answers = []
        for req in [*(msg.zoneRequests or ()), *(msg.edgeRequests or ())]:
            if req.requestStatus != "REQUESTED":
                continue
            key = (agv.serial, req.requestId)
            when = self._answered.get(key)
            if when is not None and self.now - when < self.resend_s:
                continue
            if len(self._answered) >= 1 << 14:
                self._answered.clear()  # bounded: an old answer may be sent once more
            self._answered[key] = self.now
            answers.append({"requestId": req.requestId, "grantType": "REJECTED"})
            self.counts["requests_rejected"] += 1
            log.info(
                "%s: request %s rejected (no such zone or corridor)", agv.serial, req.requestId
            )
        if answers:
            body = {**self._header(agv, "responses"), "version": version, "responses": answers}
            out.append(
                Outgoing(
                    topic(agv.manufacturer, agv.serial, "responses", version),
                    json.dumps(body).encode(),
                    "responses",
                )
            )
        return out


# ---------------------------------------------------------------------- the emulated AGV's side
def take_zone_set(agv: EmulatedAgv, message: dict) -> bool:
    """A ``zoneSet`` message for an emulated 3.0 AGV: the zone set is kept ``DISABLED`` until
    ``enableZoneSet``; one whose id it holds already is refused with a ``DUPLICATE_ZONE_SET``
    warning (3.0 section 6.4.2). False if refused."""
    zs = message["zoneSet"]
    zid = str(zs["zoneSetId"])
    rectangles_of(zs["zones"])  # raises (KeyError, TypeError, ValueError) if malformed
    agv.errors = [e for e in agv.errors if e.errorType != "DUPLICATE_ZONE_SET"]
    if zid in agv.zone_sets:
        agv.errors.append(
            Error(
                errorType="DUPLICATE_ZONE_SET",
                errorLevel="WARNING",
                errorDescription=f"zone set {zid} is held already",
                errorReferences=[{"referenceKey": "zoneSetId", "referenceValue": zid}],
            )
        )
        agv.changed = True
        return False
    agv.zone_sets[zid] = zs
    agv.zone_status[zid] = "DISABLED"
    agv.changed = True
    return True


def enable_zone_set(agv: EmulatedAgv, zone_set_id: object) -> bool:
    """``enableZoneSet``: the zone set enabled, the others of its map disabled; False if the
    AGV does not hold it."""
    zs = agv.zone_sets.get(str(zone_set_id))
    if zs is None:
        return False
    for zid, other in agv.zone_sets.items():
        if other["mapId"] == zs["mapId"]:
            agv.zone_status[zid] = "DISABLED"
    agv.zone_status[str(zone_set_id)] = "ENABLED"
    agv.changed = True
    return True


def zone_set_states(agv: EmulatedAgv) -> list[ZoneSetState]:
    """The state report of each of ``agv``'s zone sets (its map and status)."""
    return [
        ZoneSetState(zoneSetId=zid, mapId=zs["mapId"], zoneSetStatus=agv.zone_status[zid])
        for zid, zs in agv.zone_sets.items()
    ]


def order_zone_conflict(agv: EmulatedAgv, order: Order) -> str | None:
    """The id of an enabled ``BLOCKED`` zone the order's route (from where the AGV stands,
    node to node) enters, or None."""
    zones = [
        z
        for zid, zs in agv.zone_sets.items()
        if agv.zone_status.get(zid) == "ENABLED"
        for z in zs["zones"]
        if z.get("zoneType") == "BLOCKED"
    ]
    if not zones:
        return None
    route = [(agv.x, agv.y)] + [
        (n.nodePosition.x, n.nodePosition.y) for n in order.nodes if n.nodePosition is not None
    ]
    hit = path_enters(route, rectangles_of(zones))
    return None if hit is None else str(zones[hit]["zoneId"])
