"""An independent VDA 5050 2.1 implementation against gastwin (issue 28 item 5): the
``vda5050-sdk`` package (PyPI, 0.2.0, speaks 2.1.0; the only 2.1 implementation found on the
registries reachable here) drives gastwin's emulated AGV in 2.1 mode over a real Mosquitto,
validating every state against its own bundled schemas and its typed models; and its
VehicleClient, as an AGV, is driven by gastwin's master in 2.1."""

from __future__ import annotations

import asyncio
import threading
from datetime import UTC, datetime

import pytest

from desim.fleet.bus import BrokerAddress, EmulatorNode
from desim.fleet.common import SimClock
from desim.fleet.emulator import FleetEmulator
from desim.scenario import load_scenario, with_run_options
from desim.station import build_station

vda5050 = pytest.importorskip("vda5050", reason="vda5050-sdk is not installed (the dev extra)")
pytest.importorskip("aiomqtt", reason="aiomqtt is not installed (the dev extra)")


def _drive(url: str, version: str) -> dict:
    """vda5050-sdk's MasterClient sends one order (to a neighbour cell, ending in an
    ``inspect``) and a ``cancelOrder`` to gastwin's emulated agv0 speaking ``version``."""
    from vda5050 import Action, BlockingType, MasterClient, MasterConfig, OrderBuilder

    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20, robots=1)
    station = build_station(sc)
    emu = FleetEmulator(
        sc, 1, SimClock(10, datetime.now(UTC)), station=station, alarms=False,
        versions={"agv0": version},
    )  # fmt: skip
    node = EmulatorNode(emu, BrokerAddress.parse(url))
    th = threading.Thread(target=node.run, args=(600.0,), daemon=True)
    th.start()
    agv = emu.agvs[0]
    grid = station.grid
    here = grid.cell_at_xy(agv.x, agv.y)
    goal = next(
        (here[0] + dr, here[1] + dc)
        for dr, dc in ((0, 1), (1, 0), (0, -1), (-1, 0))
        if grid.passable[here[0] + dr, here[1] + dc]
    )
    gx, gy = grid.cell_center_xy(goal)
    out: dict = {"errors": [], "states": [], "issues": []}

    async def run() -> None:
        cfg = MasterConfig(broker_url=url, validate_messages=True, protocol_version="2.1.0")
        async with MasterClient(cfg) as mc:
            mc.on_error(lambda e: out["errors"].append(e))
            mc.on_state(lambda s, _key: out["states"].append(s))
            mc.on_progress_issue(lambda issue, _key: out["issues"].append(issue))
            for _ in range(100):  # the AGV's first states
                if out["states"] or out["errors"]:
                    break
                await asyncio.sleep(0.05)
            inspect = Action(
                action_id="sdk-inspect-1",
                action_type="inspect",
                blocking_type=BlockingType.HARD,
                action_parameters=[{"key": "serviceTime", "value": 20.0}],
            )
            order = (
                OrderBuilder(order_id="SDK-1", manufacturer="gastwin", serial_number="agv0")
                .add_node("start", x=agv.x, y=agv.y, theta=0.0, map_id="station",
                          allowed_deviation_xy=0.5)
                .add_edge("start", "goal")
                .add_node("goal", x=gx, y=gy, theta=0.0, map_id="station",
                          allowed_deviation_xy=0.5, actions=[inspect])
                .build()
            )  # fmt: skip
            out["dispatch"] = await mc.dispatch(order, target="gastwin/agv0")
            out["inspected"] = await mc.wait_for_action("gastwin/agv0", "sdk-inspect-1", timeout=20)
            out["after_order"] = out["states"][-1] if out["states"] else None
            await mc.cancel_order("gastwin/agv0", action_id="sdk-cancel-1")
            out["cancelled"] = await mc.wait_for_action("gastwin/agv0", "sdk-cancel-1", timeout=10)
            out["metrics"] = mc.metrics

    try:
        asyncio.run(run())
    finally:
        node.stop()
        th.join(10)
    out["emulator"] = dict(emu.counts)
    return out


def test_vda5050_sdk_master_drives_gastwin_s_2_1_agv(mosquitto):
    r = _drive(mosquitto.url, "2.1.0")
    assert r["errors"] == [] and r["metrics"].validation_failures == 0
    assert r["dispatch"].accepted
    assert r["inspected"] and r["cancelled"]
    s = r["after_order"]
    assert s.last_node_id == "goal" and s.order_id == "SDK-1"
    assert {(a.action_id, a.action_status.value) for a in s.action_states} >= {
        ("sdk-inspect-1", "FINISHED")
    }
    assert not [i for i in r["issues"] if i.kind.value != "ORDER_COMPLETE"]
    assert r["emulator"] == {"orders": 1, "instant_actions": 1}


@pytest.mark.slow
def test_vda5050_sdk_refuses_a_state_that_breaks_2_1(mosquitto, monkeypatch):
    """The control: 2.1 states with a fractional battery reach (2.1's tables: whole metres;
    what the emulator sent before this interop found it) are refused by the typed 2.1
    client, so the test above can fail."""
    import desim.fleet.versions as versions

    to_wire = versions.to_wire

    def fractional_reach(kind: str, data: dict, version: str) -> dict:
        out = to_wire(kind, data, version)
        battery = out.get("batteryState") if kind == "state" else None
        if battery is not None and "reach" in battery:
            battery["reach"] = battery["reach"] + 0.5
        return out

    monkeypatch.setattr(versions, "to_wire", fractional_reach)
    r = _drive(mosquitto.url, "2.1.0")
    assert r["errors"] and not r["inspected"]


@pytest.mark.slow
def test_gastwin_s_master_drives_a_vda5050_sdk_2_1_vehicle(mosquitto):
    """The other direction: vda5050-sdk's VehicleClient (its own order acceptance, state
    publishing and schema validation of what it receives) as agv0, driven by gastwin's master
    speaking 2.1; the vehicle's behaviour (drive node to node at the scenario's speed, run
    each action for its serviceTime) is this test's."""
    import math

    from vda5050 import ActionStatus, VehicleClient, VehicleConfig

    from desim.fleet.bus import MasterNode
    from desim.fleet.master import MasterCore
    from desim.policy import make_policy

    speed = 30.0
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=20, robots=1)
    station = build_station(sc)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    core = MasterCore(
        sc, pol, 1, SimClock(speed, datetime.now(UTC)), station=station,
        versions={"agv0": "2.1.0"}, validate_incoming=True,
    )  # fmt: skip
    master = MasterNode(core, BrokerAddress.parse(mosquitto.url))
    x0, y0 = station.grid.cell_center_xy(station.docks[0])
    seen: dict = {"orders": 0, "actions": 0}
    result: dict = {}

    async def vehicle() -> None:
        cfg = VehicleConfig(
            manufacturer="gastwin", serial_number="agv0", broker_url=mosquitto.url,
            protocol_version="2.1.0", validate_messages=True, state_interval=1.0,
        )  # fmt: skip
        async with VehicleClient(cfg) as vc:
            vc.update_position(x=x0, y=y0, theta=0.0, map_id="station")
            pos = [x0, y0]

            async def drive(order) -> None:
                seen["orders"] += 1
                for i, n in enumerate(order.nodes):
                    p = n.node_position
                    if i:
                        d = math.hypot(p.x - pos[0], p.y - pos[1])
                        await asyncio.sleep(d / sc.robots.speed_mps / speed)
                        e = order.edges[i - 1]
                        vc.mark_edge_traversed(e.edge_id, e.sequence_id)
                    pos[:] = [p.x, p.y]
                    vc.update_position(x=p.x, y=p.y, theta=0.0, map_id="station")
                    vc.mark_node_traversed(n.node_id, n.sequence_id)
                    for a in n.actions:
                        seen["actions"] += 1
                        vc.report_action(
                            a.action_id, ActionStatus.RUNNING, action_type=a.action_type
                        )
                        await vc.publish_state()
                        service = next(
                            (float(q.value) for q in a.action_parameters or [] if q.key == "serviceTime"),
                            0.0,
                        )  # fmt: skip
                        await asyncio.sleep(service / speed)
                        vc.report_action(
                            a.action_id, ActionStatus.FINISHED, action_type=a.action_type
                        )
                        await vc.publish_state()

            tasks = set()

            def on_order(order) -> None:
                task = asyncio.get_running_loop().create_task(drive(order))
                tasks.add(task)
                task.add_done_callback(tasks.discard)

            vc.on_order(on_order)
            while not result.get("done"):
                await asyncio.sleep(0.1)
            result["errors"] = list(vc.publisher.snapshot().errors)

    th = threading.Thread(target=lambda: asyncio.run(vehicle()), daemon=True)
    th.start()
    s = master.run(sc.horizon.horizon_s)
    result["done"] = True
    th.join(15)
    assert result["errors"] == []  # the vehicle found gastwin's orders valid and acceptable
    assert s["accounted"] and s["rejected"] == {} and s["completed"] >= 1
    assert seen["orders"] >= 1 and s["counts"]["states"] > 10
