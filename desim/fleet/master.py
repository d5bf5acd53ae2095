"""Master control's state logic, without a broker: a twin of the fleet fed by VDA 5050 messages.

:class:`MasterCore` takes messages in (:meth:`~MasterCore.receive`: topic, raw payload) and
gives messages out (a list of :class:`Outgoing`); :meth:`~MasterCore.tick` brings it to a
simulated instant. It is put together from one mixin per job, each in its module:

- :mod:`desim.fleet.checks`: message checks (topic and identity, parsing, plausibility,
  duplicates and order), before anything else sees a message;
- :mod:`desim.fleet.twin`: the fleet's twin (:class:`AgvTwin` per AGV: position, battery, what
  it runs, faults and recoveries, the prediction between reports, the calibrator's feed);
- :mod:`desim.fleet.dispatch`: the tasks (schedule, alarms, queue) and the decisions (the
  plant's own :class:`~desim.decision.Decision` through :mod:`desim.fleet.decide`);
- :mod:`desim.fleet.intake`: one-off tasks and alarms from the intake topic, answered;
- :mod:`desim.fleet.orders`: decisions as VDA 5050 orders and instant actions;
- :mod:`desim.fleet.updates`: order updates (the next task appended to the running order);
- :mod:`desim.fleet.factsheet`: each AGV's factsheet (speed, battery) and visualization;
- :mod:`desim.fleet.report`: the twin's view and the run's summary;
- :mod:`desim.fleet.zones`: the station's zones: no path into one, the 3.0 zone set and
  request answers.

This module holds the state they share (:meth:`MasterCore.__init__`).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping

from desim.fleet.checks import Checks
from desim.fleet.common import (
    MANUFACTURER,
    MAP_ID,
    HeaderIds,
    Outgoing,
    SimClock,
    TaskSchedule,
    agv_serials,
    only_routine,
)
from desim.fleet.decide import DecisionBoard
from desim.fleet.dispatch import Dispatch
from desim.fleet.factsheet import AgvSheets
from desim.fleet.fleetfile import FleetFile, Frame
from desim.fleet.intake import INTAKE_TOPIC, Intake
from desim.fleet.orders import Orders
from desim.fleet.plan import PlanSchedule
from desim.fleet.report import Reports
from desim.fleet.twin import AgvTwin, FleetTwin
from desim.fleet.updates import OrderUpdates
from desim.fleet.versions import DEFAULT_VERSION, VERSIONS, interfaces, normalize
from desim.fleet.zones import Zones
from desim.policy import Policy
from desim.queues import TaskQueue
from desim.records import Task
from desim.scenario import Scenario
from desim.station import StationMap, build_station
from desim.twin import Calibrator

__all__ = ["AgvTwin", "MasterCore"]

log = logging.getLogger("desim.fleet")


class MasterCore(
    Checks, FleetTwin, Dispatch, Intake, Orders, OrderUpdates, AgvSheets, Reports, Zones
):
    """Master control of one fleet. ``policy`` is already reset; ``clock`` maps message
    timestamps to simulated seconds. ``serials`` default to ``agv0..agv{M-1}``, all of
    ``manufacturer``; a ``fleet`` file (:mod:`desim.fleet.fleetfile`) names them instead (each
    by its own manufacturer and serial number, the scenario's robot count being the file's AGVs
    plus ``discover_max`` slots for AGVs ``--discover`` admits), with its mapId and map frame.
    ``order_updates``: append an AGV's next task to its running order, decided
    ``lookahead_s`` simulated seconds before its inspection ends (:mod:`desim.fleet.updates`)."""

    def __init__(
        self,
        scenario: Scenario,
        policy: Policy,
        seed: int,
        clock: SimClock,
        *,
        serials: list[str] | None = None,
        manufacturer: str = MANUFACTURER,
        station: StationMap | None = None,
        stale_s: float = 60.0,
        resend_s: float = 15.0,
        validate_incoming: bool = False,
        max_resends: int = 3,
        backoff_s: float = 5.0,
        backoff_max_s: float = 120.0,
        max_orders_per_min: int = 6,
        cancel_timeout_s: float | None = None,
        position_tol_m: float | None = None,
        max_message_bytes: int = 256 * 1024,
        fleet: FleetFile | None = None,
        discover_max: int = 0,
        order_updates: bool = False,
        lookahead_s: float = 5.0,
        versions: Mapping[str, str] | None = None,
    ):
        self.scenario = scenario
        self.policy = policy
        self.seed = seed
        self.clock = clock
        self.station = station if station is not None else build_station(scenario)
        self.manufacturer = manufacturer
        self.fleet = fleet
        self.map_id = MAP_ID if fleet is None else fleet.map_id
        #: the AGVs' map frame (None: the station's own, nothing to transform)
        self.frame: Frame | None = None if fleet is None or fleet.frame.identity else fleet.frame
        self.discover = fleet is not None and discover_max > 0
        if fleet is None:
            serials = serials if serials is not None else agv_serials(scenario.robots.count)
            self.agvs = [AgvTwin(s, i, manufacturer=manufacturer) for i, s in enumerate(serials)]
        else:
            if fleet.robots(discover_max) != scenario.robots.count:
                raise ValueError(
                    f"{fleet.source}: {fleet.robots(discover_max)} robots, the scenario has "
                    f"{scenario.robots.count} (desim.fleet.fleetfile.fleet_scenario)"
                )
            self.agvs = [
                AgvTwin(e.serial_number, i, manufacturer=e.manufacturer)
                for i, e in enumerate(fleet.agvs)
            ]
            n = len(self.agvs)
            self.agvs += [
                AgvTwin(f"slot{k}", n + k, manufacturer="", vacant=True)
                for k in range(discover_max)
            ]
        self._by_serial = {a.serial: a for a in self.agvs if not a.vacant}
        self._by_key = {a.key: a for a in self.agvs if not a.vacant}
        self.log_every_s = 60.0  # identity refusals: one log line per cause this often (wall)
        self._refusal_log: dict[str, tuple[float, int]] = {}
        # the VDA 5050 version each AGV speaks (by serial; 2.0.0 unless told: a fleet file's
        # `version`, or ``versions``), and the topic prefixes they use (uagv/v2 always: unknown
        # AGVs are refused by name there; --discover: every version's)
        if versions is None and fleet is not None:
            versions = {e.serial_number: e.version for e in fleet.agvs if e.version is not None}
        self.versions = {s: normalize(v) for s, v in (versions or {}).items()}
        unknown = sorted(set(self.versions) - set(self._by_serial))
        if unknown:
            raise ValueError(f"versions: no AGV with serial {unknown[0]!r} in the fleet")
        known = VERSIONS if self.discover else [DEFAULT_VERSION, *self.versions.values()]
        self._interfaces = frozenset(interfaces(known))
        self._zone_init()  # the station's zone set (desim.fleet.zones)
        # routine tasks: the scenario's Poisson arrivals, or a plan's rounds (plan.use_plan)
        self.schedule: TaskSchedule | PlanSchedule = TaskSchedule(
            only_routine(scenario), seed, self.station
        )
        self.queue = TaskQueue(scenario.tasks.levels)
        self.tasks: dict[int, Task] = {}
        self.next_task_id = 0
        self.calibrator = Calibrator(scenario, scenario.twin.calibration_rate)
        self.board = DecisionBoard(scenario, seed, self.station)
        self.stale_s = stale_s
        self.resend_s = resend_s
        self.validate_incoming = validate_incoming
        self.max_resends = max_resends
        self.max_message_bytes = max_message_bytes
        self.order_updates, self.lookahead_s = order_updates, lookahead_s
        self.backoff_s, self.backoff_max_s = backoff_s, backoff_max_s
        self.max_orders_per_min = max_orders_per_min
        self.cancel_timeout_s = 2.0 * resend_s if cancel_timeout_s is None else cancel_timeout_s
        cell_m = self.station.grid.cell_m
        if position_tol_m is None:
            position_tol_m = 0.5 * cell_m if fleet is None else fleet.frame.snap_tolerance_m
        self.position_tol_m = position_tol_m
        self.counts: Counter[str] = Counter()
        self.rejected: Counter[str] = Counter()
        self.ignored: Counter[str] = Counter()
        self.position_errors: list[float] = []  # twin's prediction vs each report (m)
        self.position_errors_moving: list[float] = []  # the same, reports of a moving AGV
        self.dispatch_latency_s: list[float] = []  # wall seconds, free report -> order out
        self.completed: list[int] = []
        self.dropped: list[int] = []
        self.now: float = 0.0
        self._last_header: dict[tuple[str, str], tuple[int, float]] = {}
        self._task_of_action: dict[str, int] = {}
        self._action_owner: dict[str, tuple[str, str]] = {}  # actionId -> (orderId, serial)
        self._order_seq = 0
        self._headers = HeaderIds(self.manufacturer, clock)
        self._preempt_asked: set[int] = set()
        self._cancel_pending: list[AgvTwin] = []
        self._wills: set[tuple[str, int, str]] = set()
        self._seen_errors: set[tuple[str, str, str, str]] = set()
        # what the store (desim.fleet.store) keeps: orders sent since its last commit, how
        # many completed/dropped ids it has, the routine arrivals taken, the alarm ids seen
        self.durable = False
        self._topic = ""  # of the message being handled (for the log)
        self._orders_out: list[tuple[str, int, str, int | None, str]] = []
        self._stored_done = self._stored_dropped = 0
        self._schedule_taken = 0
        self._alarm_ids: set[str] = set()
        # the intake's accepted requests ("client/id" -> answer) and those not yet stored
        self._intake_ids: dict[str, dict] = {}
        self._intake_out: list[tuple[str, int, str]] = []

    def vda_version(self, agv: AgvTwin) -> str:
        """The VDA 5050 version ``agv`` speaks (what the master writes to it and expects)."""
        return self.versions.get(agv.serial, DEFAULT_VERSION)

    def topic_prefixes(self) -> list[str]:
        """The topic prefixes (``uagv/v2``, ``uagv/v3``) of the fleet's AGVs."""
        return sorted(self._interfaces)

    # ------------------------------------------------------------------ the service's edge
    def receive(self, topic_: str, payload: bytes, wall: float | None = None) -> list[Outgoing]:
        """Handle one message from the bus; never raises: bad input is counted
        (:mod:`desim.fleet.checks`), and an error in handling it is contained: logged with the
        message, counted as ``handler_errors``, and the master goes on."""
        try:
            if topic_ == INTAKE_TOPIC:
                self.counts["received"] += 1
                return self._on_intake(payload)
            return self._receive(topic_, payload, wall)
        except Exception:
            self.counts["handler_errors"] += 1
            log.exception("handling a message on %s failed: %r", topic_, bytes(payload[:300]))
            return []

    def tick(self, now: float, wall: float | None = None) -> list[Outgoing]:
        """Bring the master to simulated time ``now`` (:meth:`Dispatch._tick`); never raises:
        an error is contained, logged, counted as ``tick_errors``."""
        try:
            return self._tick(now, wall)
        except Exception:
            self.counts["tick_errors"] += 1
            log.exception("the master's step to t = %.3f s failed", now)
            return []
