"""The master's and the emulator's state logic, without a broker (desim.fleet.loopback)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from desim.fleet.common import ALARM_TOPIC, topic
from desim.fleet.emulator import EmulatedAgv
from desim.fleet.loopback import Loopback
from desim.fleet.messages import Action, ActionParameter, Node, NodePosition, Order, iso_timestamp
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides, with_run_options
from desim.sim import Simulation


def _scenario(slots=30, **over):
    sc = with_run_options(load_scenario("gas_station"), horizon_slots=slots)
    return with_overrides(sc, **over) if over else sc


def _accounted(master):
    s = master.summary()
    assert s["accounted"], s
    assert s["completed"] + s["dropped"] + s["open"] == s["generated"]
    return s


def test_bus_run_matches_the_in_process_plant():
    sc = _scenario(60)
    lb = Loopback(sc, "greedy", 1)
    lb.run(sc.horizon.horizon_s)
    s = _accounted(lb.master)
    sim = Simulation(sc, 1)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    m = sim.run(pol).metrics()
    assert s["generated"] == sim.generated  # same arrivals: schedule inside, alarms by bus
    assert abs(s["completion_pct"] - m.completion_pct) <= 5.0
    assert s["position_err_m_p95"] <= 1.0 and s["position_err_m_p95_moving"] <= 1.0
    assert s["rejected"] == {} and s["ignored"] == {}


def test_a_state_twice_is_ignored_and_an_older_one_too():
    lb = Loopback(_scenario(), "greedy", 2)
    lb.run(30)
    m = lb.master
    agv = lb.emulator.agvs[0]
    t = topic("gastwin", "agv0", "state")
    new = json.loads(agv.state(lb.emulator.header(agv, "state")).model_dump_json(exclude_none=True))
    m.receive(t, json.dumps(new).encode())
    m.receive(t, json.dumps(new).encode())
    assert m.ignored["duplicate"] == 1
    old = dict(new, headerId=new["headerId"] - 5)
    m.receive(t, json.dumps(old).encode())
    assert m.ignored["out_of_order"] == 1
    late = dict(new, headerId=new["headerId"] + 1, timestamp=iso_timestamp(lb.clock.wall(0.0)))
    m.receive(t, json.dumps(late).encode())
    assert m.ignored["out_of_order"] == 2


def test_a_stale_agv_is_a_fault_its_task_returns_and_it_recovers():
    sc = _scenario(40)
    lb = Loopback(sc, "greedy", 3, master_kwargs={"stale_s": 20.0})
    m = lb.master
    while not any(a.task is not None for a in m.agvs):
        lb.step(1.0)
    agv = next(a for a in m.agvs if a.task is not None)
    task = agv.task
    lb.cut.add(agv.index)
    lb.run(lb.t + 30)
    assert agv.fault == "stale" and m.counts["fault_stale"] == 1
    assert task in m.tasks and (m.tasks[task].robot != agv.index) or task in m.completed
    lb.cut.clear()
    lb.run(sc.horizon.horizon_s)
    s = _accounted(m)
    assert s["counts"]["recovered"] >= 1 and s["counts"]["reconnects"] >= 1
    assert not agv.fault


def test_connection_broken_is_a_fault_once_the_agv_is_silent():
    """A CONNECTIONBROKEN stops dispatch to the AGV at once and faults it (its task back to
    the queue) when no state of it follows within the grace; its next state recovers it and,
    as it still runs the task, reclaims the task (issue 28: no longer a fault at once)."""
    lb = Loopback(_scenario(), "greedy", 4)
    m = lb.master
    while not any(a.task is not None for a in m.agvs):
        lb.step(1.0)
    agv = next(a for a in m.agvs if a.task is not None)
    task = agv.task
    lb._to_master(lb.emulator.connection(lb.emulator.agvs[agv.index], "CONNECTIONBROKEN"))
    assert agv.will_t is not None and not m.is_free(agv) and agv.fault == ""
    lb.cut.add(agv.index)  # the link is down: nothing of it comes through
    end = lb.t + m._will_grace(agv) + 1.0
    while agv.fault == "" and lb.t < end:
        lb.step(0.5)
    assert agv.fault == "connectionbroken" and m.counts["requeued"] == 1
    assert task in m.completed or m.tasks[task].robot != agv.index  # back to the queue
    lb.cut.clear()
    lb.run(lb.t + 5)
    assert not agv.fault  # its next state recovers it
    assert m.counts["recovered"] == 1
    lb.run(_scenario().horizon.horizon_s)
    _accounted(m)


def test_a_last_will_of_a_live_agv_is_refused_as_forged():
    """A CONNECTIONBROKEN while the AGV's fresh states keep coming, with no ONLINE after it,
    is refused and counted (``forged_will``): no fault, its task stays with it."""
    lb = Loopback(_scenario(), "greedy", 4)
    m = lb.master
    while not any(a.task is not None for a in m.agvs):
        lb.step(1.0)
    agv = next(a for a in m.agvs if a.task is not None)
    task = agv.task
    lb._to_master(lb.emulator.connection(lb.emulator.agvs[agv.index], "CONNECTIONBROKEN"))
    lb.run(lb.t + m._will_grace(agv) + 2.0)
    assert agv.will_t is None and agv.fault == "" and m.rejected["forged_will"] == 1
    assert m.counts.get("faults", 0) == 0 and m.counts.get("requeued", 0) == 0
    assert m.tasks[task].robot == agv.index or task in m.completed
    lb.run(_scenario().horizon.horizon_s)
    _accounted(m)


def test_a_break_then_online_is_a_fault_even_with_states_between():
    """CONNECTIONBROKEN, a state, then ONLINE (a reconnection whose first state overtook its
    ONLINE): the break was real, the AGV is faulted at the ONLINE."""
    lb = Loopback(_scenario(), "greedy", 4)
    m = lb.master
    lb.run(10)
    emu = lb.emulator.agvs[1]
    lb._to_master(lb.emulator.connection(emu, "CONNECTIONBROKEN"))
    lb.step(0.2)
    lb._to_master(lb.emulator.connection(emu, "ONLINE"))
    assert m.counts["fault_connectionbroken"] == 1 and m.rejected.get("forged_will", 0) == 0


def test_lossy_link_orders_are_resent_duplicates_ignored_nothing_lost():
    sc = _scenario(60)
    lb = Loopback(sc, "greedy", 2, drop=0.1, duplicate=0.05)
    lb.run(sc.horizon.horizon_s)
    s = _accounted(lb.master)
    e = lb.emulator.counts
    assert e["dropped_in"] > 0 and e["dropped_out"] > 0 and e["duplicated"] > 0
    assert s["ignored"]["duplicate"] == e["duplicated"]  # every duplicate is caught
    assert s["counts"]["resent"] >= 1  # the orders that were lost went again
    # what arrived is what was counted: 4 ONLINE, the alarms, states and the duplicates
    received = s["counts"]["received"] - 4 - s["counts"]["alarms"]
    assert s["counts"]["states"] + s["ignored"]["duplicate"] == received
    assert s["completed"] >= 0.7 * s["generated"]


def test_faults_of_the_scenario_put_tasks_back_and_lose_none():
    sc = _scenario(60, **{"faults.mtbf_s": 600.0, "faults.repair_s": 120.0})
    lb = Loopback(sc, "greedy", 6)
    lb.run(sc.horizon.horizon_s)
    s = _accounted(lb.master)
    assert s["counts"]["fault_error"] >= 2 and s["counts"]["recovered"] >= 1


def test_alarm_preempts_a_routine_task_with_cancel_then_order():
    sc = _scenario(
        60, **{"tasks.preempt": True, "tasks.emergent.rate_per_min": 0.0, "robots.count": 1}
    )
    out = []
    lb = Loopback(sc, "greedy", 7, tap=out.append)
    m = lb.master
    while not (m.agvs[0].task is not None and lb.emulator.agvs[0].driving):
        lb.step(1.0)
    old = m.agvs[0].task
    point = next(p.id for p in lb.master.station.points if p.id != m.tasks[old].point)
    lb._to_master(
        type(out[0])(ALARM_TOPIC, json.dumps({"point": point, "kind": "alarm"}).encode(), "alarm")
    )
    n = len(out)
    lb.step(1.0)
    # the cancel goes out; the task changes hands only once the AGV's state confirms it
    assert m.counts["preemptions_asked"] == 1 and m.counts["preempted"] == 0
    assert m.agvs[0].task == old and m.tasks[old].state.value != "waiting"
    lb.step(1.0)
    kinds = [o.kind for o in out[n:]]
    assert "instantActions" in kinds and kinds.index("instantActions") < kinds.index("order")
    assert m.counts["preempted"] == 1 and m.counts["cancels_confirmed"] == 1, m.counts
    assert m.tasks[m.agvs[0].task].emergent and m.tasks[old].state.value == "waiting"
    lb.run(sc.horizon.horizon_s)
    _accounted(m)


def test_fuzzed_messages_never_crash_and_are_counted():
    lb = Loopback(_scenario(), "greedy", 8)
    lb.run(60)
    m = lb.master
    rng = np.random.default_rng(0)
    agv = lb.emulator.agvs[1]
    good = json.loads(
        agv.state(lb.emulator.header(agv, "state")).model_dump_json(exclude_none=True)
    )
    junk = [None, "x", -1, 10**40, 1e308, float("nan"), [], {}, True, "9" * 500]
    before = m.counts["received"]
    for i in range(1000):
        kind = i % 6
        serial = "agv1" if rng.random() < 0.8 else f"ghost{i}"
        t = topic("gastwin", serial, "state")
        if kind == 0:
            payload = bytes(rng.integers(0, 256, size=int(rng.integers(1, 40)), dtype=np.uint8))
        else:
            msg = json.loads(json.dumps(good))
            msg["headerId"] = 10**6 + i
            keys = list(msg)
            if kind == 1:
                msg.pop(keys[int(rng.integers(len(keys)))])
            elif kind == 2:
                msg[keys[int(rng.integers(len(keys)))]] = junk[int(rng.integers(len(junk)))]
            elif kind == 3:
                msg["agvPosition"]["x"] = junk[int(rng.integers(len(junk)))]
            elif kind == 4:
                msg["batteryState"]["batteryCharge"] = 1e300
                if (i // 6) % 2:
                    msg["batteryState"]["batteryCharge"] = 50
                    msg["timestamp"] = "2999-01-01T00:00:00.000Z"  # would shadow every later state
            else:
                t = [ALARM_TOPIC, "uagv/v2/gastwin", topic("gastwin", serial, "bogus")][i % 3]
            payload = json.dumps(msg, allow_nan=True).encode()
        m.receive(t, payload)
        m.tick(m.now)
    handled = m.counts["received"] - before
    assert handled == 1000
    counted = sum(m.rejected.values()) + sum(m.ignored.values())
    assert counted >= 900, (m.rejected, m.ignored)
    assert m.rejected["future_timestamp"] >= 50
    states = m.counts["states"]
    lb.run(lb.t + 60)  # and the master goes on, taking agv1's true states again
    assert m.counts["states"] >= states + 4 * 60 * 0.9
    _accounted(m)


def _order(x, y, nodes, service=10.0):
    nodes_ = [
        Node(
            nodeId=f"n{i}",
            sequenceId=2 * i,
            released=True,
            actions=[],
            nodePosition=NodePosition(x=px, y=py, mapId="station", allowedDeviationXy=0.5),
        )
        for i, (px, py) in enumerate([(x, y), *nodes])
    ]
    nodes_[-1].actions.append(
        Action(
            actionType="inspect",
            actionId="a1",
            blockingType="HARD",
            actionParameters=[
                ActionParameter(key="serviceTime", value=service),
                ActionParameter(key="kind", value="gauge_reading"),
            ],
        )
    )
    return Order(
        headerId=0,
        timestamp=iso_timestamp(),
        manufacturer="gastwin",
        serialNumber="agv0",
        orderId="o1",
        orderUpdateId=0,
        nodes=nodes_,
        edges=[],
    )


def test_emulated_agv_drives_node_by_node_at_plant_speed_and_energy():
    sc = with_overrides(
        _scenario(),
        **{
            "noise.speed_noise": 0.0,
            "noise.energy_noise": 0.0,
            "noise.service_noise": 0.0,
            "noise.speed_bias": 0.2,
        },
    )
    agv = EmulatedAgv("agv0", 0, sc, 0.0, 0.0, 400.0, seed=1)
    assert agv.accept_order(_order(0.0, 0.0, [(3.0, 4.0), (3.0, 10.0)]))
    agv.advance(5.0 / 1.2 + 1e-6)  # the first edge: 5 m at 1.2 m/s
    assert agv.last_node == "n1" and math.hypot(agv.x - 3, agv.y - 4) < 1e-5 and agv.driving
    agv.advance(11.0 / 1.2 + 1e-6)
    assert agv.last_node == "n2" and agv.action_status["a1"] == "RUNNING" and not agv.driving
    assert agv.battery_wh == pytest.approx(400.0 - 11 * sc.robots.move_wh_per_m, abs=1e-5)
    agv.advance(11.0 / 1.2 + 10.0 + 1e-6)
    assert agv.action_status["a1"] == "FINISHED"
    assert agv.battery_wh == pytest.approx(
        400.0 - 11 * 0.05 - sc.tasks.kinds["gauge_reading"].inspect_wh, abs=1e-6
    )


def test_emulated_agv_rejects_an_order_that_starts_elsewhere():
    agv = EmulatedAgv("agv0", 0, _scenario(), 0.0, 0.0, 400.0, seed=1)
    assert not agv.accept_order(_order(5.0, 5.0, [(6.0, 6.0)]))
    assert agv.order is None and agv.errors[0].errorType == "noRouteError"


def test_cancel_order_stops_and_fails_the_actions():
    agv = EmulatedAgv("agv0", 0, _scenario(), 0.0, 0.0, 400.0, seed=1)
    agv.accept_order(_order(0.0, 0.0, [(10.0, 0.0)]))
    agv.advance(3.0)
    from desim.fleet.messages import InstantActions

    agv.instant(
        InstantActions(
            headerId=0,
            timestamp=iso_timestamp(),
            manufacturer="gastwin",
            serialNumber="agv0",
            actions=[Action(actionType="cancelOrder", actionId="c", blockingType="HARD")],
        )
    )
    x = agv.x
    agv.advance(10.0)
    assert agv.x == x and 0 < x < 10 and agv.action_status == {"a1": "FAILED", "c": "FINISHED"}


def test_an_off_map_position_is_refused_before_dispatch_sees_it():
    """Issue 25 defect 1 without a broker: an idle AGV reporting x = y = 500 (inside the old
    10x-extent box) with an alarm waiting made the next dispatch raise IndexError."""
    lb = Loopback(_scenario(10), "greedy", 1)
    lb.run(5)
    m = lb.master
    agv = lb.emulator.agvs[3]
    st = json.loads(agv.state(lb.emulator.header(agv, "state")).model_dump_json(exclude_none=True))
    st["headerId"] += 1000
    st["agvPosition"]["x"] = st["agvPosition"]["y"] = 500.0
    m.receive(topic("gastwin", "agv3", "state"), json.dumps(st).encode())
    m.receive(ALARM_TOPIC, json.dumps({"point": 2, "kind": "alarm"}).encode())
    m.tick(m.now)
    assert m.rejected["position_off_map"] == 1 and not m.agvs[3].position_ok
    assert m.counts["dispatch_errors"] == 0 and m.counts["tick_errors"] == 0
    lb.run(lb.t + 5)  # its true states make it plausible again
    assert m.agvs[3].position_ok
    _accounted(m)


def test_emulator_only_some_agvs():
    """``only`` emulates part of the fleet (the rest is another program's, e.g. the
    vda-5050-lib AGVs of benchmarks/chaos.py): those AGVs, with their fleet index (their RNG
    streams and docks), the same as in the whole fleet."""
    from desim.fleet.common import SimClock
    from desim.fleet.emulator import FleetEmulator

    sc = with_run_options(load_scenario("gas_station"), robots=3)
    whole = FleetEmulator(sc, 1, SimClock(1.0))
    part = FleetEmulator(sc, 1, SimClock(1.0), only=["agv0", "agv2"])
    assert [a.serial for a in part.agvs] == ["agv0", "agv2"]
    assert [a.index for a in part.agvs] == [0, 2]
    by = {a.serial: a for a in whole.agvs}
    for a in part.agvs:
        assert (a.x, a.y, a.last_node) == (by[a.serial].x, by[a.serial].y, by[a.serial].last_node)
