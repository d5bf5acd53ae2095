"""Pydantic models of the VDA 5050 2.0 messages gastwin sends and reads.

Master and emulator work on these 2.0 models for every AGV; :func:`dump` with a ``version``
writes a message as that version has it (2.1, 3.0: :func:`desim.fleet.versions.to_wire`), and
:func:`parse` reads one of that version (:func:`~desim.fleet.versions.from_wire`).

Only the fields gastwin uses are modelled; incoming messages may carry more (ignored), and
outgoing ones are dumped without ``None`` fields (:func:`dump`), so that everything gastwin
publishes validates against the official schemas (:mod:`desim.fleet.schema`). Units follow
the standard: metres, radians, m/s, percent of battery.
"""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "VERSION",
    "Action",
    "ActionParameter",
    "ActionState",
    "AgvPosition",
    "BatteryState",
    "Connection",
    "Edge",
    "EdgeState",
    "Error",
    "Header",
    "InstantActions",
    "MapState",
    "Node",
    "NodePosition",
    "NodeState",
    "Order",
    "Request",
    "SafetyState",
    "State",
    "Velocity",
    "Visualization",
    "ZoneSetState",
    "dump",
    "iso_timestamp",
    "parse",
    "parse_timestamp",
]

VERSION = "2.0.0"

BlockingType = Literal["NONE", "SOFT", "HARD"]
ActionStatus = Literal["WAITING", "INITIALIZING", "PAUSED", "RUNNING", "FINISHED", "FAILED"]


class _Msg(BaseModel):
    model_config = ConfigDict(extra="ignore", populate_by_name=True)


_M = TypeVar("_M", bound=BaseModel)


def iso_timestamp(t: datetime | None = None) -> str:
    """ISO 8601 UTC with milliseconds and a ``Z``, as the standard's examples write it."""
    t = datetime.now(UTC) if t is None else t.astimezone(UTC)
    return t.strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


def parse_timestamp(text: str) -> datetime:
    """The instant of an ISO 8601 timestamp (``Z`` or an offset; naive means UTC)."""
    t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    return t if t.tzinfo is not None else t.replace(tzinfo=UTC)


class Header(_Msg):
    headerId: int = Field(ge=0)
    timestamp: str
    version: str = VERSION
    manufacturer: str
    serialNumber: str


class ActionParameter(_Msg):
    key: str
    value: list | bool | float | int | str


class Action(_Msg):
    actionType: str
    actionId: str
    blockingType: BlockingType
    actionDescription: str | None = None
    actionParameters: list[ActionParameter] | None = None

    def parameter(self, key: str, default: Any = None) -> Any:
        """The value of the action parameter ``key``, ``default`` when absent."""
        for p in self.actionParameters or ():
            if p.key == key:
                return p.value
        return default


class NodePosition(_Msg):
    x: float
    y: float
    mapId: str
    theta: float | None = None
    allowedDeviationXy: float | None = Field(default=None, ge=0)
    allowedDeviationTheta: float | None = Field(default=None, ge=0)


class Node(_Msg):
    nodeId: str
    sequenceId: int = Field(ge=0)
    released: bool
    actions: list[Action]
    nodePosition: NodePosition | None = None
    nodeDescription: str | None = None


class Edge(_Msg):
    edgeId: str
    sequenceId: int = Field(ge=0)
    released: bool
    startNodeId: str
    endNodeId: str
    actions: list[Action]
    maxSpeed: float | None = None
    length: float | None = None


class Order(Header):
    orderId: str
    orderUpdateId: int = Field(ge=0)
    nodes: list[Node] = Field(min_length=1)
    edges: list[Edge]


class InstantActions(Header):
    actions: list[Action]
    #: the same actions under their VDA 5050 1.x name, which vda-5050-lib 1.4 requires for 2.0
    #: too (it refuses instantActions without it); the official 2.0 schema allows the extra key
    instantActions: list[Action] | None = None


class AgvPosition(_Msg):
    x: float
    y: float
    theta: float
    mapId: str
    positionInitialized: bool
    localizationScore: float | None = Field(default=None, ge=0, le=1)
    deviationRange: float | None = None


class Velocity(_Msg):
    vx: float | None = None
    vy: float | None = None
    omega: float | None = None


class NodeState(_Msg):
    nodeId: str
    sequenceId: int = Field(ge=0)
    released: bool
    nodePosition: NodePosition | None = None


class EdgeState(_Msg):
    edgeId: str
    sequenceId: int = Field(ge=0)
    released: bool


class ActionState(_Msg):
    actionId: str
    actionStatus: ActionStatus
    actionType: str | None = None
    resultDescription: str | None = None


class BatteryState(_Msg):
    batteryCharge: float
    charging: bool
    reach: int | float | None = Field(default=None, ge=0)  # uint32 metres; floats read too


class Error(_Msg):
    errorType: str
    errorLevel: Literal["WARNING", "FATAL"]
    errorDescription: str | None = None
    errorReferences: list[dict[str, Any]] | None = None


class SafetyState(_Msg):
    eStop: Literal["AUTOACK", "MANUAL", "REMOTE", "NONE"] = "NONE"
    fieldViolation: bool = False


class ZoneSetState(_Msg):
    """VDA 5050 3.0: a zone set the AGV holds (``state.zoneSets``)."""

    zoneSetId: str
    mapId: str
    zoneSetStatus: Literal["ENABLED", "DISABLED"]


class Request(_Msg):
    """VDA 5050 3.0: a request of the AGV (``state.zoneRequests``, ``state.edgeRequests``)."""

    requestId: str
    requestType: str
    requestStatus: str
    zoneId: str | None = None
    zoneSetId: str | None = None
    edgeId: str | None = None
    sequenceId: int | None = None


class MapState(_Msg):
    """VDA 5050 2.1 and 3.0: a map the AGV holds (``state.maps``)."""

    mapId: str
    mapVersion: str
    mapStatus: Literal["ENABLED", "DISABLED"]


class State(Header):
    orderId: str
    orderUpdateId: int = Field(ge=0)
    lastNodeId: str
    lastNodeSequenceId: int = Field(ge=0)
    nodeStates: list[NodeState]
    edgeStates: list[EdgeState]
    driving: bool
    actionStates: list[ActionState]
    #: VDA 5050 3.0 only (its instant actions' states, apart): None, so not sent, for 2.x
    instantActionStates: list[ActionState] | None = None
    batteryState: BatteryState
    operatingMode: Literal["AUTOMATIC", "SEMIAUTOMATIC", "MANUAL", "SERVICE", "TEACHIN"]
    errors: list[Error]
    safetyState: SafetyState
    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None
    paused: bool | None = None
    distanceSinceLastNode: float | None = None
    #: VDA 5050 2.1 and 3.0 (None, so not sent, for 2.0): the maps the AGV holds
    maps: list[MapState] | None = None
    #: VDA 5050 3.0 only (None, so not sent, for 2.x): zone sets held, requests stated
    zoneSets: list[ZoneSetState] | None = None
    zoneRequests: list[Request] | None = None
    edgeRequests: list[Request] | None = None


class Connection(Header):
    connectionState: Literal["ONLINE", "OFFLINE", "CONNECTIONBROKEN"]


class Visualization(Header):
    agvPosition: AgvPosition | None = None
    velocity: Velocity | None = None


#: the topic a message model goes on (what :func:`dump` translates it as)
_KIND = {
    "Order": "order",
    "InstantActions": "instantActions",
    "State": "state",
    "Connection": "connection",
    "Visualization": "visualization",
}


def dump(message: BaseModel, version: str = VERSION) -> bytes:
    """The JSON payload of a message as published (no ``None`` fields), in VDA 5050
    ``version`` (2.0 unless told: then the model's own fields, unchanged)."""
    data = message.model_dump(mode="json", exclude_none=True)
    if version != VERSION:
        from desim.fleet.versions import to_wire

        data = to_wire(_KIND[type(message).__name__], data, version)
    return json.dumps(data).encode()


def parse(model: type[_M], data: Any, version: str = VERSION) -> _M:
    """The message ``model`` of a decoded payload of VDA 5050 ``version`` (raises pydantic's
    ``ValidationError`` if it does not fit)."""
    if version != VERSION:
        from desim.fleet.versions import from_wire

        data = from_wire(_KIND[model.__name__], data, version)
    return model.model_validate(data)
