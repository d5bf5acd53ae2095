"""The bus viewer's plant is a read-only view of what the master's twin tells, not a fake
plant: scenario, station, horizon, the clock and the robots of the last twin view."""

from __future__ import annotations

import dataclasses
import json
from types import SimpleNamespace

import pytest

from desim.fleet.loopback import Loopback
from desim.scenario import load_scenario, with_run_options
from web_viewer.bus import BusPlantView, BusRunner


def test_the_bus_view_follows_the_twin_and_cannot_be_changed():
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=30)
    lb = Loopback(sc, "greedy", 1)
    runner = BusRunner(sc, "mqtt://127.0.0.1:1", station=lb.master.station)  # never connects
    assert isinstance(runner.view, BusPlantView)
    assert runner.view.now == 0.0 and runner.view.robots == ()  # nothing told yet
    assert runner.view.horizon_s == sc.horizon.horizon_s and runner.view.scenario is sc
    lb.step(60.0)
    payload = json.dumps(lb.master.twin_view()).encode()
    runner._on_message(None, None, SimpleNamespace(payload=payload))
    assert runner.view.now == pytest.approx(lb.t)
    assert [r.id for r in runner.view.robots] == list(range(sc.robots.count))
    with pytest.raises(dataclasses.FrozenInstanceError):
        runner.view.now = 0.0  # type: ignore[misc]
