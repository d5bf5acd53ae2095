"""Shared helpers of the plant tests: small scenarios and trace invariants."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

from desim.policy import make_policy
from desim.records import Status
from desim.scenario import Scenario, load_scenario, parse_scenario, with_overrides
from desim.sim import Simulation
from desim.trace import (
    Assigned,
    ChargeEnd,
    ChargeStart,
    Dropped,
    IdleEnd,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    Requeued,
    TaskArrived,
    TraceEvent,
)

CORRIDOR = """\
; a straight 7 m corridor from the dock to one point
##########
#D......p#
########V#
##########
"""


def layout_scenario(tmp_path: Path, name: str, layout: str, **overrides: Any) -> Scenario:
    """One robot on ``layout`` (written to tmp_path), one 30 s task kind; no arrivals, no noise."""
    (tmp_path / f"{name}.txt").write_text(layout)
    data = {
        "name": name,
        "station": {"layout": f"{name}.txt"},
        "robots": {"count": 1},
        "tasks": {
            "routine_rate_per_min": 0.0,
            "kinds": {"gauge_reading": {"service_s": 30.0, "inspect_wh": 1.0}},
            "emergent": {"rate_per_min": 0.0},
        },
        "noise": {"speed_noise": 0.0, "energy_noise": 0.0, "service_noise": 0.0},
        "horizon": {"slot_s": 60.0, "horizon_slots": 5},
    }
    sc = parse_scenario(data, name, base_dir=str(tmp_path))
    return with_overrides(sc, **overrides) if overrides else sc


def corridor_scenario(tmp_path: Path, **overrides: Any) -> Scenario:
    """One robot, one dock, one point 7 m away; no arrivals, no noise."""
    return layout_scenario(tmp_path, "corridor", CORRIDOR, **overrides)


def tiny(**overrides: Any) -> Scenario:
    sc = load_scenario("tiny")
    return with_overrides(sc, **overrides) if overrides else sc


def run(scenario: Scenario, seed: int, policy: str = "greedy", check=None) -> Simulation:
    """Run to the horizon; ``check(sim)`` is called before every answer."""
    sim = Simulation(scenario, seed=seed)
    pol = make_policy(policy, scenario)
    pol.reset(seed)
    while (d := sim.run_until_decision()) is not None:
        if check is not None:
            check(sim)
        sim.answer(d, pol.act(d))
    if check is not None:
        check(sim)
    return sim


def check_batteries(sim: Simulation) -> None:
    cap = sim.scenario.robots.battery_wh
    for r in sim.robots:
        b = sim.battery_now(r)
        assert 0.0 <= b <= cap + 1e-9, (r.id, b)


_STARTS = (LegStart, InspectStart, ChargeStart)
_ENDS = {LegEnd: LegStart, InspectEnd: InspectStart, ChargeEnd: ChargeStart}


def check_trace(events: list[TraceEvent], sim: Simulation) -> None:
    """Invariants every trace must hold (docs/ARCHITECTURE.md habit 7)."""
    last_t = 0.0
    activity: dict[int, type | None] = defaultdict(lambda: None)
    state: dict[int, str] = {}
    for ev in events:
        assert ev.t >= last_t, f"time ran back at {ev}"
        last_t = ev.t
        if isinstance(ev, _STARTS):
            assert activity[ev.robot] is None, f"robot {ev.robot} in two activities at {ev}"
            activity[ev.robot] = type(ev)
        elif type(ev) in _ENDS:
            assert activity[ev.robot] is _ENDS[type(ev)], f"unmatched end {ev}"
            activity[ev.robot] = None
        elif isinstance(ev, IdleEnd):
            assert activity[ev.robot] is None, f"idle while busy: {ev}"
        if isinstance(ev, TaskArrived):
            assert ev.task not in state
            state[ev.task] = "waiting"
        elif isinstance(ev, Assigned):
            assert state[ev.task] == "waiting", ev
            state[ev.task] = "assigned"
        elif isinstance(ev, InspectStart):
            assert state[ev.task] == "assigned", ev
            state[ev.task] = "in_service"
        elif isinstance(ev, InspectEnd) and ev.completed:
            assert state[ev.task] == "in_service", ev
            state[ev.task] = "done"
        elif isinstance(ev, Requeued):
            assert state[ev.task] in ("assigned", "in_service"), ev
            state[ev.task] = "waiting"
        elif isinstance(ev, Dropped):
            assert state[ev.task] == "waiting", ev
            state[ev.task] = "dropped"
    # nothing lost, nothing twice: every generated task is in exactly one state
    open_states = {t.id: t.state.value for t in sim.tasks.values()}
    for task, st in state.items():
        if st in ("done", "dropped"):
            assert task not in open_states, (task, st)
        else:
            assert open_states.get(task) == st, (task, st, open_states.get(task))
    assert len(state) == sim.generated
    waiting_ids = sorted(t.id for t in sim.queue.ordered())
    assert waiting_ids == sorted(t for t, st in state.items() if st == "waiting")
    busy = [r for r in sim.robots if r.status not in (Status.IDLE, Status.FAILED, Status.QUEUED)]
    for r in busy:
        assert activity[r.id] is not None or r.status is Status.QUEUED
