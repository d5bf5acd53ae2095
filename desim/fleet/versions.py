"""The VDA 5050 versions gastwin speaks (2.0.0, 2.1.0, 3.0.0) and the translation between them.

Master and emulator work on one set of message models, those of 2.0 (:mod:`desim.fleet.messages`).
What goes on the bus for an AGV of another version is translated at the edge:
:func:`to_wire` turns a 2.0-shaped message (a decoded dict, as :func:`~desim.fleet.messages.dump`
makes it) into that version's JSON, :func:`from_wire` turns a received message of that version
into the 2.0 shape before the model parses it. For 2.0 both are the identity, so what gastwin
publishes for 2.0 AGVs stays byte for byte what it was.

The differences that matter to the messages gastwin sends and reads (docs/ARCHITECTURE.md,
"VDA 5050 versions", lists them with what gastwin does about each):

- 2.1: ``nodePosition.allowedDeviationXY`` (the 2.0.0 schema's ``allowedDeviationXy`` was a
  typo the 2.0 errata fixed); the 1.x name ``instantActions`` beside ``actions`` (kept for
  vda-5050-lib 1.4, a 2.0 library) is not sent; the ``PAUSED`` action status is gone from the
  schema's enum (the emulator never reports it).
- 3.0: topic ``uagv/v3/...``; ``agvPosition`` -> ``mobileRobotPosition`` (``positionInitialized``
  -> ``localized``), ``batteryState`` -> ``powerSupply`` (``batteryCharge`` -> ``stateOfCharge``,
  ``reach`` -> ``range``), instant actions' states in their own ``instantActionStates``
  (required), ``*Description`` -> ``*Descriptor`` for actions, nodes and edges, ``resultDescription``
  -> ``actionResult``, ``maxSpeed`` -> ``maximumSpeed``, ``allowedDeviationXY`` an ellipse
  ``{a, b, theta}``, ``safetyState.eStop`` -> ``activeEmergencyStop`` (no ``AUTOACK``),
  ``CONNECTIONBROKEN`` -> ``CONNECTION_BROKEN`` (and ``HIBERNATING``), error levels
  ``WARNING/URGENT/CRITICAL/FATAL``, predefined error types (``START_NODE_OUT_OF_RANGE``...),
  operating mode ``TEACH_IN`` (and ``STARTUP``, ``INTERVENED``), and an instant action's
  ``blockingType`` may only be ``NONE``.
- both: the battery's ``reach`` (3.0: ``range``) is sent as whole metres, the documents'
  ``uint32`` (the schemas say only "number"; a typed 2.1 client, vda5050-sdk, refuses a
  fraction).
"""

from __future__ import annotations

import copy
from typing import Any

__all__ = [
    "DEFAULT_VERSION",
    "INTERFACE_NAME",
    "VERSIONS",
    "from_wire",
    "interface",
    "interfaces",
    "major",
    "normalize",
    "schema_dir",
    "to_wire",
    "version_of_header",
]

#: the versions gastwin speaks, as the header's ``version`` carries them
VERSIONS = ("2.0.0", "2.1.0", "3.0.0")
DEFAULT_VERSION = "2.0.0"
#: the topic's first level: the 3.0 document's example writes ``vda5050/v3/...``, but the
#: interface name is the project's choice ("Name of the used interface"); gastwin keeps ``uagv``
#: so that its topics differ between versions only in the major version
INTERFACE_NAME = "uagv"

#: error types of gastwin's emulator (2.0 names, as vda-5050-lib 1.4 reports them) and the
#: 3.0 predefined types that mean the same (3.0 section 6.6.5.4)
_ERROR_TYPES_V3 = {
    "noRouteError": "START_NODE_OUT_OF_RANGE",
    "orderError": "VALIDATION_FAILURE",
    "validationError": "INVALID_INSTANT_ACTION",
    "zoneRouteError": "NO_ROUTE_TO_TARGET",
}
_ERROR_LEVELS_FROM_V3 = {"URGENT": "WARNING", "CRITICAL": "WARNING"}
_MODES_FROM_V3 = {"TEACH_IN": "TEACHIN", "STARTUP": "MANUAL", "INTERVENED": "SEMIAUTOMATIC"}
_CONNECTION_FROM_V3 = {"CONNECTION_BROKEN": "CONNECTIONBROKEN", "HIBERNATING": "OFFLINE"}


def normalize(version: str) -> str:
    """The supported version ``version`` names (``2.1``, ``2.1.0``, ``v2.1``...), or raise
    ``ValueError`` naming the versions supported."""
    found = version_of_header(version.strip().lstrip("vV"))
    if found is None:
        raise ValueError(f"VDA 5050 version {version!r} is not supported ({', '.join(VERSIONS)})")
    return found


def version_of_header(text: Any) -> str | None:
    """The supported version a header's ``version`` field (``[Major].[Minor].[Patch]``) is
    of, by major and minor (``2.1.3`` -> ``2.1.0``), or None."""
    if not isinstance(text, str):
        return None
    parts = text.split(".")
    if len(parts) < 2 or not all(p.isdigit() for p in parts[:2]):
        return None
    key = f"{int(parts[0])}.{int(parts[1])}.0"
    return key if key in VERSIONS else None


def major(version: str) -> int:
    """The major number of ``version`` (2 for ``2.1.0``)."""
    return int(version.split(".", 1)[0])


def interface(version: str) -> str:
    """The topic prefix of ``version``: ``uagv/v2`` (2.0, 2.1) or ``uagv/v3`` (3.0)."""
    return f"{INTERFACE_NAME}/v{major(version)}"


def interfaces(versions: Any) -> list[str]:
    """The topic prefixes of some versions, each once, in order of first appearance."""
    return list(dict.fromkeys(interface(v) for v in versions))


def schema_dir(version: str) -> str:
    """The folder of ``version``'s vendored schemas under ``desim/fleet/schemas``."""
    return "v" + ".".join(version.split(".")[:2])


# ---------------------------------------------------------------------- to the wire
def to_wire(kind: str, data: dict, version: str) -> dict:
    """The 2.0-shaped message ``data`` (``kind``: order, instantActions, state, connection,
    visualization) as ``version`` writes it; ``data`` itself for 2.0, else a new dict."""
    if version == "2.0.0":
        return data
    out = copy.deepcopy(data)
    if "version" in out:
        out["version"] = version
    battery = out.get("batteryState") if kind == "state" else None
    if battery is not None and "reach" in battery:  # uint32 metres in 2.1 and 3.0's tables
        battery["reach"] = int(max(battery["reach"], 0.0))
    if kind == "order":
        for n in out.get("nodes", ()):
            _position_out(n.get("nodePosition"), version)
            if major(version) >= 3:
                _rename(n, "nodeDescription", "nodeDescriptor")
                _actions_out(n.get("actions", ()))
        if major(version) >= 3:
            for e in out.get("edges", ()):
                _rename(e, "edgeDescription", "edgeDescriptor")
                _rename(e, "maxSpeed", "maximumSpeed")
                _actions_out(e.get("actions", ()))
    elif kind == "instantActions":
        out.pop("instantActions", None)  # the 1.x name, for vda-5050-lib 1.4 (a 2.0 library)
        if major(version) >= 3:
            _actions_out(out.get("actions", ()))
            for a in out.get("actions", ()):
                a["blockingType"] = "NONE"  # 3.0: the only blocking type of an instant action
    elif kind == "state":
        for n in out.get("nodeStates", ()):
            p = n.get("nodePosition")
            if p is not None and major(version) >= 3:  # 3.0: x, y, theta, mapId only
                for key in ("allowedDeviationXy", "allowedDeviationXY", "allowedDeviationTheta"):
                    p.pop(key, None)
            else:
                _position_out(p, version)
        if major(version) >= 3:
            _state_out_v3(out)
    elif kind == "connection":
        if major(version) >= 3 and out.get("connectionState") == "CONNECTIONBROKEN":
            out["connectionState"] = "CONNECTION_BROKEN"
    elif kind == "visualization" and major(version) >= 3:
        _rename(out, "agvPosition", "mobileRobotPosition")
        _localized(out.get("mobileRobotPosition"))
    return out


def _rename(d: dict, old: str, new: str) -> None:
    """Rename key ``old`` to ``new`` in place, keeping its place among the keys."""
    if old not in d:
        return
    items = [(new if k == old else k, v) for k, v in d.items()]
    d.clear()
    d.update(items)


def _position_out(p: dict | None, version: str) -> None:
    if p is None or "allowedDeviationXy" not in p:
        return
    _rename(p, "allowedDeviationXy", "allowedDeviationXY")
    if major(version) >= 3:  # an ellipse: semi-axes a (along theta) and b; a circle here
        r = p["allowedDeviationXY"]
        p["allowedDeviationXY"] = {"a": r, "b": r, "theta": 0.0}


def _actions_out(actions) -> None:
    for a in actions:
        _rename(a, "actionDescription", "actionDescriptor")


def _localized(p: dict | None) -> None:
    if p is not None:
        _rename(p, "positionInitialized", "localized")
        _rename(p, "mapDescription", "mapDescriptor")


def _state_out_v3(out: dict) -> None:
    _rename(out, "agvPosition", "mobileRobotPosition")
    _localized(out.get("mobileRobotPosition"))
    b = out.pop("batteryState", None)
    if b is not None:
        power: dict[str, Any] = {
            "stateOfCharge": min(max(float(b["batteryCharge"]), 0.0), 100.0),
            "charging": b["charging"],
        }
        for old, new in (("batteryVoltage", "batteryVoltage"), ("batteryHealth", "batteryHealth")):
            if old in b:
                power[new] = b[old]
        if "reach" in b:
            power["range"] = b["reach"]
        out["powerSupply"] = power
    for key in ("actionStates", "instantActionStates"):
        for s in out.get(key, ()):
            _rename(s, "actionDescription", "actionDescriptor")
            _rename(s, "resultDescription", "actionResult")
    out.setdefault("instantActionStates", [])
    for e in out.get("errors", ()):
        e["errorType"] = _ERROR_TYPES_V3.get(e["errorType"], e["errorType"])
    safety = out.get("safetyState")
    if safety is not None:
        _rename(safety, "eStop", "activeEmergencyStop")
        if safety.get("activeEmergencyStop") == "AUTOACK":
            safety["activeEmergencyStop"] = "REMOTE"
    if out.get("operatingMode") == "TEACHIN":
        out["operatingMode"] = "TEACH_IN"


# ---------------------------------------------------------------------- from the wire
def from_wire(kind: str, data: Any, version: str) -> Any:
    """A received message of ``version`` in the 2.0 shape the models parse (``data`` itself
    for 2.0 or anything not a dict: the model then refuses it)."""
    if version == "2.0.0" or not isinstance(data, dict):
        return data
    out = copy.deepcopy(data)
    v3 = major(version) >= 3
    if kind == "order":
        for n in _dicts(out.get("nodes")):
            _position_in(n.get("nodePosition"))
            if v3:
                _rename(n, "nodeDescriptor", "nodeDescription")
                _actions_in(n.get("actions"))
        if v3:
            for e in _dicts(out.get("edges")):
                _rename(e, "edgeDescriptor", "edgeDescription")
                _rename(e, "maximumSpeed", "maxSpeed")
                _actions_in(e.get("actions"))
    elif kind == "instantActions" and v3:
        _actions_in(out.get("actions"))
    elif kind == "state":
        for n in _dicts(out.get("nodeStates")):
            _position_in(n.get("nodePosition"))
        if v3:
            _state_in_v3(out)
    elif kind == "connection" and v3:
        state = out.get("connectionState")
        if isinstance(state, str):
            out["connectionState"] = _CONNECTION_FROM_V3.get(state, state)
    elif kind == "visualization" and v3:
        _rename(out, "mobileRobotPosition", "agvPosition")
        p = out.get("agvPosition")
        if isinstance(p, dict):
            _rename(p, "localized", "positionInitialized")
    return out


def _dicts(items: Any) -> list[dict]:
    return [x for x in items if isinstance(x, dict)] if isinstance(items, list) else []


def _position_in(p: Any) -> None:
    if not isinstance(p, dict) or "allowedDeviationXY" not in p:
        return
    dev = p.pop("allowedDeviationXY")
    if isinstance(dev, dict):  # 3.0's ellipse: its smaller semi-axis (the safe circle)
        axes = [v for v in (dev.get("a"), dev.get("b")) if isinstance(v, int | float)]
        dev = min(axes) if axes else None
    if dev is not None:
        p["allowedDeviationXy"] = dev


def _actions_in(actions: Any) -> None:
    for a in _dicts(actions):
        _rename(a, "actionDescriptor", "actionDescription")


def _state_in_v3(out: dict) -> None:
    _rename(out, "mobileRobotPosition", "agvPosition")
    p = out.get("agvPosition")
    if isinstance(p, dict):
        _rename(p, "localized", "positionInitialized")
        _rename(p, "mapDescriptor", "mapDescription")
    power = out.pop("powerSupply", None)
    if isinstance(power, dict):
        battery = {"batteryCharge": power.get("stateOfCharge"), "charging": power.get("charging")}
        if "range" in power:
            battery["reach"] = power["range"]
        out["batteryState"] = battery
    # the master follows every action by its id: instant actions' states join the others
    instant = out.pop("instantActionStates", None)
    if isinstance(instant, list) and isinstance(out.get("actionStates"), list):
        out["actionStates"] = out["actionStates"] + instant
    for s in _dicts(out.get("actionStates")):
        _rename(s, "actionDescriptor", "actionDescription")
        _rename(s, "actionResult", "resultDescription")
        if s.get("actionStatus") == "RETRIABLE":  # failed, waits for a retry gastwin never sends
            s["actionStatus"] = "FAILED"
    for e in _dicts(out.get("errors")):
        level = e.get("errorLevel")
        if isinstance(level, str):
            e["errorLevel"] = _ERROR_LEVELS_FROM_V3.get(level, level)
    safety = out.get("safetyState")
    if isinstance(safety, dict):
        _rename(safety, "activeEmergencyStop", "eStop")
    mode = out.get("operatingMode")
    if isinstance(mode, str):
        out["operatingMode"] = _MODES_FROM_V3.get(mode, mode)
