"""What an AGV says of itself beside its state: its ``factsheet`` and its ``visualization``.

A mixin of :class:`desim.fleet.master.MasterCore`.

- ``uagv/v2/{m}/{s}/factsheet`` (VDA 5050 2.0 section 6.15, usually retained): the twin takes
  the AGV's ``physicalParameters.speedMax`` (m/s) as that AGV's nominal speed in place of the
  scenario's (its prediction between reports drives it at ``speedMax`` times the calibrated
  factor, the fleet's measured speed over the scenario's nominal one), and a battery capacity
  where the factsheet gives one: VDA 5050 2.0's factsheet has no battery field, so gastwin
  reads the extension ``typeSpecification.batteryCapacityWh`` (Wh) where a vendor provides it,
  and the AGV's ``batteryCharge`` (%) is then a share of that capacity. A factsheet that does
  not parse, or whose values are not finite and positive, is refused and counted
  (``factsheet``); the AGV keeps the scenario's values.
- ``uagv/v2/{m}/{s}/visualization`` (section 6.14: position and velocity at a higher rate than
  the state): the position only, through the same checks as a state's (finite, on the
  station's free cells or snapped onto one within the tolerance; refused and counted
  otherwise), each topic with its own header order. It moves the twin's position and the
  instant its prediction starts from; everything else (faults, staleness, what the AGV runs)
  comes from states alone.
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict

from desim.fleet.common import Outgoing
from desim.fleet.messages import Header, Visualization, parse_timestamp

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore
    from desim.fleet.twin import AgvTwin

__all__ = ["AgvSheets", "Factsheet"]


class _Part(BaseModel):
    model_config = ConfigDict(extra="allow")


class PhysicalParameters(_Part):
    speedMax: float
    speedMin: float | None = None


class TypeSpecification(_Part):
    seriesName: str | None = None
    batteryCapacityWh: float | None = None  # gastwin's reading of a vendor extension


class Factsheet(Header):
    """The part of a VDA 5050 2.0 factsheet the twin reads (the rest is allowed, not read)."""

    model_config = ConfigDict(extra="allow")
    typeSpecification: TypeSpecification | None = None
    physicalParameters: PhysicalParameters | None = None


def _positive(v: float | None) -> bool:
    return v is None or (math.isfinite(v) and v > 0)


class AgvSheets:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: factsheets and visualization."""

    def _on_factsheet(self: MasterCore, agv: AgvTwin, payload: bytes) -> list[Outgoing]:
        msg = self._parse(Factsheet, payload, "factsheet")
        if msg is None:
            return []
        phys, spec = msg.physicalParameters, msg.typeSpecification
        speed = phys.speedMax if phys is not None else None
        capacity = spec.batteryCapacityWh if spec is not None else None
        if not (_positive(speed) and _positive(capacity)):
            return self._reject("factsheet")
        self.counts["factsheets"] += 1
        agv.factsheet = json.loads(payload)  # as published (it parsed: a JSON object)
        if speed is not None:
            agv.speed_mps = float(speed)
        if capacity is not None:
            agv.battery_cap_wh = float(capacity)
        return []

    def _on_visualization(self: MasterCore, agv: AgvTwin, payload: bytes) -> list[Outgoing]:
        msg = self._parse(Visualization, payload, "visualization")
        if msg is None or msg.agvPosition is None:
            return []
        p = msg.agvPosition
        if p.mapId != self.map_id:
            return self._refuse("wrong_map", agv.serial, f"mapId {p.mapId[:40]!r}")
        if self.frame is not None:
            self._to_station(msg)
        grid = self.station.grid
        span = 10.0 * grid.cell_m * max(grid.passable.shape)
        if not all(math.isfinite(v) and abs(v) < span for v in (p.x, p.y, p.theta)):
            return self._reject("implausible")
        refused = self._on_map(agv, msg)
        if refused:
            return self._reject(refused)
        if not self._fresh(agv, "visualization", msg.headerId, msg.timestamp):
            return []
        t = self.clock.at(parse_timestamp(msg.timestamp))
        if not agv.seen or t < agv.t_pos:
            return []  # a position older than the last one known, or before any state
        self.counts["visualizations"] += 1
        agv.x, agv.y, agv.theta, agv.t_pos = p.x, p.y, p.theta, t
        self._project(agv)
        return []

    def nominal_speed(self: MasterCore, agv: AgvTwin) -> float:
        """The speed the twin predicts ``agv`` at: the calibrated fleet speed, scaled to the
        AGV's own nominal speed where its factsheet gives one."""
        if agv.speed_mps is None:
            return self.calibrator.speed_mps
        return agv.speed_mps * self.calibrator.speed_mps / self.scenario.robots.speed_mps

    def battery_capacity(self: MasterCore, agv: AgvTwin) -> float:
        """``agv``'s battery capacity (Wh): its factsheet's, else the scenario's."""
        return (
            agv.battery_cap_wh
            if agv.battery_cap_wh is not None
            else self.scenario.robots.battery_wh
        )
