"""The plant's robots as VDA 5050 AGVs, without a broker.

:class:`EmulatedAgv` executes orders node by node: it drives each edge at the plant's speed
(nominal speed times the scenario's bias and a per-order noise factor, as the plant draws per
leg), spends the plant's energy per metre, idle power when standing, the task's inspection
energy over its service time, charges at ``robots.charge_w`` until full after ``startCharging``,
and fails with the scenario's MTBF (a FATAL error for ``faults.repair_s``; an empty battery is
swapped during that repair). It accepts an order whose first node lies within its allowed
deviation of where it stands, rejects others with a ``noRouteError`` (as vda-5050-lib does; other refusals are
``orderError``s, both naming the order in their ``errorReferences``), and obeys the instant
actions ``cancelOrder``, ``startCharging`` and ``stopCharging``.

:class:`FleetEmulator` holds the fleet and the station's alarm system (the plant's emergent
arrivals for the seed, :class:`~desim.fleet.common.TaskSchedule`), and turns time into
messages: a state on every change and at least every ``state_period_s``.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field

import numpy as np
from pydantic import ValidationError

from desim.fleet.common import (
    ALARM_TOPIC,
    MANUFACTURER,
    MAP_ID,
    HeaderIds,
    Outgoing,
    SimClock,
    TaskSchedule,
    agv_serials,
    only_alarms,
    topic,
)
from desim.fleet.fleetfile import FleetFile
from desim.fleet.messages import (
    VERSION,
    ActionState,
    AgvPosition,
    BatteryState,
    Connection,
    EdgeState,
    Error,
    InstantActions,
    MapState,
    NodeState,
    Order,
    SafetyState,
    State,
    Velocity,
    dump,
    iso_timestamp,
    parse,
)
from desim.fleet.versions import interface, major, normalize
from desim.fleet.zones import enable_zone_set, order_zone_conflict, take_zone_set, zone_set_states
from desim.rng import stream
from desim.scenario import Scenario
from desim.station import StationMap, build_station

__all__ = ["EmulatedAgv", "FleetEmulator"]

ORDER_ERROR_TYPES = ("orderError", "noRouteError", "orderUpdateError", "zoneRouteError")
#: the map an emulated 2.1 or 3.0 AGV reports it holds, enabled (``state.maps``)
STATION_MAP = MapState(mapId=MAP_ID, mapVersion="1", mapStatus="ENABLED")


@dataclass
class _Running:
    action_id: str
    kind: str
    end_t: float
    wh_per_s: float


@dataclass
class EmulatedAgv:
    """One AGV. Positions m, battery Wh, times simulated s."""

    serial: str
    index: int
    scenario: Scenario
    x: float
    y: float
    battery_wh: float
    seed: int
    theta: float = 0.0
    t: float = 0.0
    order: Order | None = None
    order_update: int = 0
    last_node: str = ""
    last_seq: int = 0
    next_node: int = 0  # index into order.nodes of the node being driven to
    base_end: int = -1  # index into order.nodes of the last released (base) node
    action_status: dict[str, str] = field(default_factory=dict)
    action_type: dict[str, str] = field(default_factory=dict)
    running: _Running | None = None
    charging: bool = False
    driving: bool = False
    speed_mps: float = 0.0
    wh_per_m: float = 0.0
    fault_until: float = -math.inf
    next_fault_t: float = math.inf
    errors: list[Error] = field(default_factory=list)
    changed: bool = True
    distance_m: float = 0.0
    refuse_instant: bool = False  # answer every instant action with a validationError
    manufacturer: str = MANUFACTURER  # its identity on the bus (a fleet file's AGVs: their own)
    map_id: str = MAP_ID  # the mapId it reports (positions are in that map's frame)
    queued: list = field(default_factory=list)  # actions an update added to the node it runs at
    # what the benchmarks read: when each inspection ended and how long until the AGV's next
    # move or inspection (benchmarks/order_updates.py), never fed back into the run
    ended_t: float | None = None
    gaps_s: list[tuple[float, float]] = field(default_factory=list)
    version: str = VERSION  # the VDA 5050 version it speaks (desim.fleet.versions)
    instant_ids: set[str] = field(default_factory=set)  # its actions that came as instant
    zone_sets: dict[str, dict] = field(default_factory=dict)  # 3.0 zone sets (desim.fleet.zones)
    zone_status: dict[str, str] = field(default_factory=dict)  # zoneSetId -> ENABLED/DISABLED

    def __post_init__(self) -> None:
        self._noise = stream(self.seed, "noise", self.index)
        self._faults = stream(self.seed, "faults", self.index)
        mtbf = self.scenario.faults.mtbf_s
        if mtbf is not None:
            self.next_fault_t = float(self._faults.exponential(mtbf))

    # ------------------------------------------------------------------ orders
    def accept_order(self, order: Order) -> bool:
        """Take ``order`` (an update of the current one, or a new one once this is done)."""
        if self.faulted:
            return self._reject(order, "AGV is faulted")
        if self.order is not None and order.orderId == self.order.orderId:
            if order.orderUpdateId == self.order_update:
                return True  # a resend or duplicate of what runs: nothing to do
            return self._update(order)
        if self.order is not None and self._active():
            return self._reject(order, "an order is still running (cancel it first)")
        first = order.nodes[0]
        pos = first.nodePosition
        if pos is not None:
            dev = pos.allowedDeviationXy if pos.allowedDeviationXy is not None else 0.5
            if math.hypot(pos.x - self.x, pos.y - self.y) > dev + 1e-6:
                # as vda-5050-lib reports it (VDA 5050 2.0: the route cannot be driven)
                return self._reject(order, "first node is not where the AGV stands", "noRouteError")
        if any(n.nodePosition is None for n in order.nodes):
            return self._reject(order, "nodes without position")
        zone = order_zone_conflict(self, order) if self.zone_sets else None
        if zone is not None:  # 3.0: it will not enter a BLOCKED zone (zones.py)
            return self._reject(order, f"the route enters blocked zone {zone}", "zoneRouteError")
        self.errors = [e for e in self.errors if e.errorType not in ORDER_ERROR_TYPES]
        self.order, self.order_update = order, order.orderUpdateId
        self.base_end = _base_end(order)
        self.next_node = 0
        for n in order.nodes:
            for a in n.actions:
                self.action_status[a.actionId] = "WAITING"
                self.action_type[a.actionId] = a.actionType
        self._draw_leg_noise()
        self.changed = True
        self._arrive(0)
        return True

    def _update(self, order: Order) -> bool:
        """An order update (VDA 5050 2.0 section 6.6): a newer ``orderUpdateId`` of the running
        order whose new base starts at the last base node (the stitching node: same nodeId and
        sequenceId) while the order runs, or at the last node traversed once it is over. The
        old horizon is dropped, the new nodes and edges appended, the stitching node's actions
        added to it. A stale ``orderUpdateId`` or a base that does not start there is refused
        with an ``orderUpdateError``; the order runs on."""
        assert self.order is not None
        if order.orderUpdateId < self.order_update:
            return self._reject(
                order,
                f"orderUpdateId {order.orderUpdateId} is older than {self.order_update}",
                "orderUpdateError",
            )
        first, end = order.nodes[0], self.order.nodes[self.base_end]
        # while it runs: the base's end; once over: where it stopped
        at = (end.nodeId, end.sequenceId) if self._active() else (self.last_node, self.last_seq)
        if (first.nodeId, first.sequenceId) != at:
            return self._reject(
                order,
                f"the new base starts at {first.nodeId} (sequenceId {first.sequenceId}), not at "
                f"the last base node {at[0]} (sequenceId {at[1]})",
                "orderUpdateError",
            )
        if any(n.nodePosition is None for n in order.nodes):
            return self._reject(order, "nodes without position", "orderUpdateError")
        i = next(
            (k for k, n in enumerate(self.order.nodes) if n.sequenceId == first.sequenceId), -1
        )
        if i < 0:
            return self._reject(order, "the stitching node is not in the order", "orderUpdateError")
        old = self.order.nodes[i]
        reached = self.next_node > i
        stitch = old.model_copy(update={"actions": [*old.actions, *first.actions]})
        nodes = [*self.order.nodes[:i], stitch, *order.nodes[1:]]
        edges = [e for e in self.order.edges if e.sequenceId < first.sequenceId] + list(order.edges)
        self.errors = [e for e in self.errors if e.errorType not in ORDER_ERROR_TYPES]
        self.order = order.model_copy(update={"nodes": nodes, "edges": edges})
        self.order_update = order.orderUpdateId
        self.base_end = _base_end(self.order)
        if reached:
            self.next_node = i + 1
        for n in order.nodes:
            for a in n.actions:
                self.action_status[a.actionId] = "WAITING"
                self.action_type[a.actionId] = a.actionType
        self._draw_leg_noise()
        self.changed = True
        if reached:  # standing at the stitching node: its new actions start after its own
            self.queued.extend(first.actions)
            if self.running is None:
                self._start_queued()
        return True

    def _start_queued(self) -> None:
        while self.queued and self.running is None:
            a = self.queued.pop(0)
            if self.action_status.get(a.actionId) == "WAITING":
                self._start_action(a.actionId, a.actionType, a)

    def _reject(self, order: Order, why: str, kind: str = "orderError") -> bool:
        self.errors = [e for e in self.errors if e.errorType not in ORDER_ERROR_TYPES]
        self.errors.append(
            Error(
                errorType=kind,
                errorLevel="WARNING",
                errorDescription=f"order {order.orderId}: {why}",
                errorReferences=[
                    {"referenceKey": "topic", "referenceValue": "order"},
                    {"referenceKey": "headerId", "referenceValue": str(order.headerId)},
                    {"referenceKey": "orderId", "referenceValue": order.orderId},
                ],
            )
        )
        self.changed = True
        return False

    def _draw_leg_noise(self) -> None:
        sc = self.scenario
        eps_v, eps_e = self._noise.normal(0.0, 1.0, size=2)
        self.speed_mps = float(
            sc.robots.speed_mps
            * (1 + sc.noise.speed_bias)
            * max(0.2, 1 + sc.noise.speed_noise * eps_v)
        )
        self.wh_per_m = float(
            sc.robots.move_wh_per_m
            * (1 + sc.noise.energy_bias)
            * max(0.2, 1 + sc.noise.energy_noise * eps_e)
        )

    def _active(self) -> bool:
        if self.order is None:
            return False
        return (
            self.next_node <= self.base_end
            or self.running is not None
            or any(s in ("WAITING", "RUNNING", "INITIALIZING") for s in self.action_status.values())
        )

    @property
    def faulted(self) -> bool:
        """Whether the AGV is in a fault now (until its repair time)."""
        return self.t < self.fault_until

    def _arrive(self, i: int) -> None:
        """Node ``i`` reached: it becomes the last node; start its actions."""
        node = self.order.nodes[i]  # type: ignore[union-attr]
        self.last_node, self.last_seq = node.nodeId, node.sequenceId
        self.next_node = i + 1
        self.changed = True
        for a in node.actions:
            self._start_action(a.actionId, a.actionType, a)

    def _start_action(self, action_id: str, kind: str, action=None) -> None:
        sc = self.scenario
        if kind == "inspect":
            self._busy_again()
            nominal = float(action.parameter("serviceTime", 0.0)) if action is not None else 0.0
            kind_name = action.parameter("kind", "") if action is not None else ""
            wh = (
                sc.tasks.emergent.inspect_wh
                if kind_name == "alarm"
                else (sc.tasks.kinds[kind_name].inspect_wh if kind_name in sc.tasks.kinds else 0.0)
            )
            eps = float(self._noise.normal())
            service = max(nominal, 0.0) * max(0.2, 1 + sc.noise.service_noise * eps)
            self.running = _Running(
                action_id, kind, self.t + service, wh / service if service > 0 else 0.0
            )
            self.action_status[action_id] = "RUNNING"
            if service <= 0:
                self._finish_running()
        elif kind == "startCharging":
            self.charging = True
            self.ended_t = None
            self.action_status[action_id] = "FINISHED"
        elif kind == "stopCharging":
            self.charging = False
            self.action_status[action_id] = "FINISHED"
        else:
            self.action_status[action_id] = "FAILED"
        self.changed = True

    def _busy_again(self) -> None:
        if self.ended_t is not None:
            self.gaps_s.append((self.ended_t, self.t - self.ended_t))
            self.ended_t = None

    def _finish_running(self) -> None:
        run = self.running
        assert run is not None
        self.action_status[run.action_id] = "FINISHED"
        self.running = None
        self.changed = True
        self.ended_t = self.t
        if self.queued:
            self._start_queued()

    def restart(self) -> None:
        """A reboot where it stands: the order, its actions and its errors are forgotten."""
        self.order, self.order_update, self.next_node, self.base_end = None, 0, 0, -1
        self.action_status.clear()
        self.action_type.clear()
        self.queued.clear()
        self.instant_ids.clear()
        self.running, self.driving, self.charging = None, False, False
        self.errors = []
        self.changed = True

    def instant(self, msg: InstantActions) -> None:
        """Carry out instant actions (cancelOrder, charging, enableZoneSet; others fail)."""
        if self.refuse_instant:  # as vda-5050-lib 1.4 answers gastwin's 2.0 instantActions
            self.errors.append(
                Error(
                    errorType="validationError",
                    errorLevel="WARNING",
                    errorDescription="instantActions refused",
                    errorReferences=[
                        {"referenceKey": "topic", "referenceValue": "instantActions"},
                        {"referenceKey": "headerId", "referenceValue": str(msg.headerId)},
                    ],
                )
            )
            self.changed = True
            return
        for a in msg.actions:
            self.action_type[a.actionId] = a.actionType
            self.instant_ids.add(a.actionId)
            if a.actionType == "cancelOrder":
                self._cancel()
                self.action_status[a.actionId] = "FINISHED"
            elif a.actionType in ("startCharging", "stopCharging"):
                self._start_action(a.actionId, a.actionType, a)
            elif a.actionType == "enableZoneSet" and major(self.version) >= 3:
                ok = enable_zone_set(self, a.parameter("zoneSetId"))
                self.action_status[a.actionId] = "FINISHED" if ok else "FAILED"
            else:
                self.action_status[a.actionId] = "FAILED"
            self.changed = True

    def _cancel(self) -> None:
        """Stop where it is; the order's unfinished actions fail; its nodes are dropped."""
        self.queued.clear()
        if self.running is not None:
            self.action_status[self.running.action_id] = "FAILED"
            self.running = None
        for aid, s in self.action_status.items():
            if s in ("WAITING", "RUNNING", "INITIALIZING"):
                self.action_status[aid] = "FAILED"
        if self.order is not None:
            self.next_node = len(self.order.nodes)
        self.driving = False
        self.changed = True

    # ------------------------------------------------------------------ time
    def advance(self, t: float) -> None:
        """Run this AGV to simulated time ``t``."""
        while self.t < t - 1e-12:
            if self.faulted:
                step_end = min(t, self.fault_until)
                self.t = step_end
                if not self.faulted:
                    self._repaired()
                continue
            if self.t >= self.next_fault_t:
                self._fail("robotFault")
                continue
            horizon = min(t, self.next_fault_t)
            if self.running is not None:
                end = min(horizon, self.running.end_t)
                self._spend(self.running.wh_per_s * (end - self.t))
                self.t = end
                if self.running is not None and self.t >= self.running.end_t - 1e-12:
                    self._finish_running()
                continue
            if self.order is not None and self.next_node <= self.base_end:
                self._drive(horizon)
                continue
            self._stand(horizon)

    def _drive(self, until: float) -> None:
        assert self.order is not None  # driving means an order is under way
        target = self.order.nodes[self.next_node].nodePosition
        assert target is not None  # the master gives every node a position
        dx, dy = target.x - self.x, target.y - self.y
        dist = math.hypot(dx, dy)
        if not self.driving:
            self.driving = True
            self.changed = True
            self._busy_again()
        if dist > 1e-9:
            self.theta = math.atan2(dy, dx)
        reach = self.battery_wh / self.wh_per_m if self.wh_per_m > 0 else math.inf
        step = min(dist, self.speed_mps * (until - self.t), reach)
        if step < dist:
            frac = step / dist
            self.x += dx * frac
            self.y += dy * frac
            self.t = until if step < reach else self.t + step / self.speed_mps
        else:
            self.x, self.y = target.x, target.y
            self.t += dist / self.speed_mps
        self.distance_m += step
        self._spend(self.wh_per_m * step)
        if self.battery_wh <= 1e-9 and step < dist:
            self._fail("batteryEmpty")
            return
        if step >= dist - 1e-12:
            self._arrive(self.next_node)
            if self.next_node > self.base_end:
                self.driving = False
                self.changed = True

    def _stand(self, until: float) -> None:
        sc = self.scenario.robots
        dt = until - self.t
        if self.charging:
            need_s = (sc.battery_wh - self.battery_wh) / sc.charge_w * 3600.0
            if need_s <= dt:
                self.battery_wh = sc.battery_wh
                self.t += need_s
                self.charging = False  # full: charging ends by itself, as in the plant
                self.changed = True
            else:
                self.battery_wh += sc.charge_w * dt / 3600.0
                self.t = until
            return
        self._spend(sc.idle_w * dt / 3600.0)
        self.t = until

    def _spend(self, wh: float) -> None:
        self.battery_wh = max(self.battery_wh - wh, 0.0)

    def _fail(self, cause: str) -> None:
        self._cancel()
        self.ended_t = None
        self.charging = False
        self.fault_until = self.t + self.scenario.faults.repair_s
        self.errors.append(
            Error(errorType=cause, errorLevel="FATAL", errorDescription=f"{cause}: repair")
        )
        mtbf = self.scenario.faults.mtbf_s
        if mtbf is not None:
            self.next_fault_t = self.fault_until + float(self._faults.exponential(mtbf))
        else:
            self.next_fault_t = math.inf
        self.changed = True

    def _repaired(self) -> None:
        if any(e.errorType == "batteryEmpty" for e in self.errors):
            self.battery_wh = self.scenario.robots.battery_wh
        self.errors = [e for e in self.errors if e.errorLevel != "FATAL"]
        self.changed = True

    # ------------------------------------------------------------------ report
    def state(self, header: dict) -> State:
        """The AGV's state message now, with ``header``."""
        o = self.order
        nodes, edges = [], []
        if o is not None and self.next_node < len(o.nodes):
            nodes = [
                NodeState(
                    nodeId=n.nodeId,
                    sequenceId=n.sequenceId,
                    released=n.released,
                    nodePosition=n.nodePosition,
                )
                for n in o.nodes[self.next_node :]
            ]
            edges = [
                EdgeState(edgeId=e.edgeId, sequenceId=e.sequenceId, released=e.released)
                for e in o.edges
                if e.sequenceId > self.last_seq
            ]
        cap = self.scenario.robots.battery_wh
        v = self.speed_mps if self.driving else 0.0
        states = [
            ActionState(actionId=a, actionStatus=s, actionType=self.action_type.get(a))
            for a, s in self.action_status.items()
        ]
        instant = None
        if major(self.version) >= 3:  # 3.0: the instant actions' states apart
            instant = [a for a in states if a.actionId in self.instant_ids]
            states = [a for a in states if a.actionId not in self.instant_ids]
        return State(
            **header,
            orderId=o.orderId if o is not None else "",
            orderUpdateId=self.order_update,
            lastNodeId=self.last_node,
            lastNodeSequenceId=self.last_seq,
            nodeStates=nodes,
            edgeStates=edges,
            driving=self.driving,
            actionStates=states,
            instantActionStates=instant,
            batteryState=BatteryState(
                batteryCharge=100.0 * self.battery_wh / cap,
                charging=self.charging,
                # metres as a uint32 (VDA 5050 2.0's text; 2.1's schema: an integer)
                reach=min(int(self.battery_wh / self.scenario.robots.move_wh_per_m), 2**32 - 1),
            ),
            operatingMode="AUTOMATIC",
            errors=list(self.errors),
            safetyState=SafetyState(),
            agvPosition=AgvPosition(
                x=self.x, y=self.y, theta=self.theta, mapId=self.map_id, positionInitialized=True
            ),
            velocity=Velocity(vx=v, vy=0.0, omega=0.0),
            distanceSinceLastNode=0.0,
            maps=None
            if self.version == VERSION
            else [STATION_MAP.model_copy(update={"mapId": self.map_id})],
            zoneSets=zone_set_states(self) if major(self.version) >= 3 else None,
        )

    def forget_finished(self, keep: int = 16) -> None:
        """Drop the oldest FINISHED/FAILED action states beyond ``keep`` of them."""
        done = [a for a, s in self.action_status.items() if s in ("FINISHED", "FAILED")]
        for a in done[:-keep] if len(done) > keep else []:
            del self.action_status[a]
            self.action_type.pop(a, None)
            self.instant_ids.discard(a)


def _base_end(order: Order) -> int:
    """The index of an order's last released node (its base's end; the horizon follows)."""
    end = 0
    for i, n in enumerate(order.nodes):
        if not n.released:
            break
        end = i
    return end


def _bus_stream(seed: int) -> np.random.Generator:
    """The emulator's lossy-link stream: spawn key 100, outside :data:`desim.rng.STREAMS`
    (whose indices stay the plant's), so drops and duplicates never move the plant's numbers."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(100,))))


class FleetEmulator:
    """The fleet of ``scenario`` as AGVs ``agv0..`` plus the station's alarm system.

    ``drop``: probability that an incoming order/instant action or an outgoing state is lost;
    ``duplicate``: probability that an outgoing message is sent twice (both from the ``bus``
    RNG stream, so a run repeats); ``drop_in``: the probability for incoming messages alone
    (default: ``drop``); ``only``: the serials it emulates (default: the whole fleet; the
    others are left to another program, e.g. vda-5050-lib's virtual AGVs); ``fleet``: a fleet
    file (:mod:`desim.fleet.fleetfile`) whose AGVs it emulates instead, each by its own
    manufacturer and serial number, at its start dock, in the fleet's map frame and mapId (as
    a site's AGVs would report: the master maps them onto the station)."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        clock: SimClock,
        *,
        station: StationMap | None = None,
        manufacturer: str = MANUFACTURER,
        state_period_s: float = 1.0,
        drop: float = 0.0,
        duplicate: float = 0.0,
        alarms: bool = True,
        drop_in: float | None = None,
        only: Collection[str] | None = None,
        fleet: FleetFile | None = None,
        versions: Mapping[str, str] | None = None,
    ):
        self.scenario = scenario
        self.clock = clock
        self.station = station if station is not None else build_station(scenario)
        self.manufacturer = manufacturer
        self.state_period_s = state_period_s
        self.drop, self.duplicate = drop, duplicate
        self.drop_in = drop if drop_in is None else drop_in  # of orders and instant actions
        self.seed = seed
        self._bus_rng = _bus_stream(seed)
        grid = self.station.grid
        sc = scenario.robots
        self.agvs: list[EmulatedAgv] = []
        ids = (
            [(manufacturer, s, None, None) for s in agv_serials(sc.count)]
            if fleet is None
            else [(e.manufacturer, e.serial_number, e.dock, e.version) for e in fleet.agvs]
        )
        docks = self.station.docks
        for i, (maker, serial, dock_index, own_version) in enumerate(ids):
            if only is not None and serial not in only:
                continue  # driven by another program (e.g. vda-5050-lib AGVs beside it)
            dock = docks[i % len(docks) if dock_index is None else dock_index]
            x, y = grid.cell_center_xy(dock)
            agv = EmulatedAgv(
                serial, i, scenario, x, y, sc.battery_wh * sc.initial_battery_frac, seed
            )
            agv.manufacturer = maker
            if fleet is not None:
                agv.map_id = fleet.map_id
                agv.x, agv.y = fleet.frame.to_agv(x, y)
                agv.theta = fleet.frame.theta_to_agv(0.0)
            agv.last_node = f"c{dock[0]}-{dock[1]}"
            agv.version = normalize((versions or {}).get(serial, own_version or VERSION))
            self.agvs.append(agv)
        self._by_serial = {a.serial: a for a in self.agvs}
        self._last_sent = [-math.inf] * len(self.agvs)
        self._headers = HeaderIds(self.manufacturer, clock)
        self.schedule = TaskSchedule(only_alarms(scenario), seed, self.station) if alarms else None
        self.counts: Counter[str] = Counter()
        self.now = 0.0

    def header(self, agv: EmulatedAgv, sub: str) -> dict:
        """The next header of ``agv`` on topic ``sub``."""
        return self._headers.header(agv.serial, sub, self.now, agv.manufacturer)

    def connection(self, agv: EmulatedAgv, state: str = "ONLINE") -> Outgoing:
        """The retained connection message of ``agv`` saying ``state`` (ONLINE, OFFLINE)."""
        msg = Connection(**self.header(agv, "connection"), connectionState=state)
        v = agv.version
        return Outgoing(
            topic(agv.manufacturer, agv.serial, "connection", v), dump(msg, v), "connection"
        )

    def receive(self, topic_: str, payload: bytes) -> None:
        """An order or instant actions for one of the AGVs (bad messages are counted)."""
        parts = topic_.split("/")
        agv = self._by_serial.get(parts[3]) if len(parts) == 5 else None
        if (
            agv is None
            or "/".join(parts[:2]) != interface(agv.version)
            or agv.manufacturer != parts[2]
        ):
            self.counts["rejected"] += 1
            return
        if self.drop_in and self._bus_rng.random() < self.drop_in:
            self.counts["dropped_in"] += 1
            return
        v = agv.version
        try:
            data = json.loads(payload)
            if parts[4] == "order":
                msg = parse(Order, data, v)
                self.counts["orders"] += 1
                if not agv.accept_order(msg):
                    self.counts["orders_rejected"] += 1
            elif parts[4] == "instantActions":
                agv.instant(parse(InstantActions, data, v))
                self.counts["instant_actions"] += 1
            elif parts[4] == "zoneSet" and major(v) >= 3:
                if not take_zone_set(agv, data):
                    self.counts["zone_sets_refused"] += 1
                self.counts["zone_sets"] += 1
            else:
                self.counts["ignored"] += 1
        except (ValueError, ValidationError, KeyError, TypeError):
            self.counts["rejected"] += 1

    def step(self, now: float) -> list[Outgoing]:
        """Run every AGV to ``now``; the states due (changed, or older than the period) and
        the alarms that arose."""
        self.now = max(self.now, now)
        out: list[Outgoing] = []
        if self.schedule is not None:
            for ev in self.schedule.advance(self.now):
                payload = json.dumps(
                    {
                        "id": f"{self.manufacturer}-{self.seed}-{ev.task}",
                        "point": ev.point,
                        "kind": "alarm",
                        "priority": ev.priority,
                        "deadline_s": self.scenario.tasks.emergent.deadline_s,
                        "timestamp": iso_timestamp(self.clock.wall(ev.t)),
                    }
                ).encode()
                out.append(Outgoing(ALARM_TOPIC, payload, "alarm"))
                self.counts["alarms"] += 1
        for i, agv in enumerate(self.agvs):
            agv.advance(self.now)
            if agv.changed or self.now - self._last_sent[i] >= self.state_period_s:
                agv.changed = False
                self._last_sent[i] = self.now
                agv.forget_finished()
                msg = agv.state(self.header(agv, "state"))
                if self.drop and self._bus_rng.random() < self.drop:
                    self.counts["dropped_out"] += 1
                    continue
                v = agv.version
                o = Outgoing(topic(agv.manufacturer, agv.serial, "state", v), dump(msg, v), "state")
                out.append(o)
                if self.duplicate and self._bus_rng.random() < self.duplicate:
                    out.append(o)
                    self.counts["duplicated"] += 1
        return out

    def positions(self) -> np.ndarray:
        """Every AGV's position (x, y), one row per AGV."""
        return np.array([(a.x, a.y) for a in self.agvs])
