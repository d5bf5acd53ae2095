"""Master and emulator wired together in one process, without a broker (for tests and for
checking the state logic): every message goes through its JSON payload, as on the bus."""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime

from desim.fleet.common import ALARM_TOPIC, Outgoing, SimClock
from desim.fleet.emulator import FleetEmulator
from desim.fleet.fleetfile import FleetFile
from desim.fleet.master import MasterCore
from desim.policy import make_policy
from desim.scenario import Scenario
from desim.station import build_station

__all__ = ["Loopback"]


class Loopback:
    """``step(dt)`` moves simulated time on by ``dt`` s: the emulator reports, the master
    reads and dispatches, the emulator receives. ``tap`` sees every message published;
    ``fleet``: both sides' fleet file, ``emulated``: the emulator's own (e.g. more AGVs than
    the master's file lists, for ``--discover``).
    ``versions``: the VDA 5050 version of each AGV by serial (both sides; 2.0.0 unless told)."""

    def __init__(
        self,
        scenario: Scenario,
        policy: str,
        seed: int,
        *,
        tap: Callable[[Outgoing], None] | None = None,
        drop: float = 0.0,
        duplicate: float = 0.0,
        master_kwargs: dict | None = None,
        fleet: FleetFile | None = None,
        emulated: FleetFile | None = None,
        versions: dict[str, str] | None = None,
    ):
        self.clock = SimClock(1.0, datetime(2026, 1, 1, tzinfo=UTC))
        station = build_station(scenario)
        pol = make_policy(policy, scenario)
        pol.reset(seed)
        self.master = MasterCore(
            scenario,
            pol,
            seed,
            self.clock,
            station=station,
            fleet=fleet,
            versions=versions,
            **(master_kwargs or {}),
        )
        self.emulator = FleetEmulator(
            scenario,
            seed,
            self.clock,
            station=station,
            drop=drop,
            duplicate=duplicate,
            fleet=fleet if emulated is None else emulated,
            versions=versions,
        )
        self._index = {a.serial: a.index for a in self.emulator.agvs}
        self.tap = tap
        self.t = 0.0
        self.cut: set[int] = set()  # AGVs whose messages do not get through (a broken link)
        for agv in self.emulator.agvs:
            self._to_master(self.emulator.connection(agv))

    def _to_master(self, o: Outgoing) -> None:
        if self.tap is not None:
            self.tap(o)
        if o.topic != ALARM_TOPIC and self._index.get(o.topic.split("/")[3]) in self.cut:
            return
        for back in self.master.receive(o.topic, o.payload):
            self._to_emulator(back)

    def _to_emulator(self, o: Outgoing) -> None:
        if self.tap is not None:
            self.tap(o)
        if self._index.get(o.topic.split("/")[3]) in self.cut:
            return
        self.emulator.receive(o.topic, o.payload)

    def step(self, dt: float) -> None:
        """Move simulated time on by ``dt`` s: the emulator reports, then the master ticks."""
        self.t += dt
        for o in self.emulator.step(self.t):
            self._to_master(o)
        for o in self.master.tick(self.t):
            self._to_emulator(o)

    def run(self, until: float, dt: float = 1.0) -> None:
        """Step ``dt`` s at a time until simulated time ``until``."""
        while self.t < until - 1e-9:
            self.step(min(dt, until - self.t))
