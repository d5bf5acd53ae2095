"""The parts behind the whole-fleet allocators: the shared decoder and cost, the GA operators,
patrol shares, the routing model, Ly's common interval."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.assignment import (
    INFEASIBLE_WH,
    FleetEvaluator,
    FleetProblem,
    build_problem,
    station_tables,
)
from agents.auction import AuctionPolicy
from agents.ly_allocator import LyapunovPolicy
from agents.metaheuristics import order_crossover, swap_mutation
from agents.patrol import patrol_shares
from agents.routing import solve_routes
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.station import build_station
from tests.agents.test_allocators import _two_task_decision


def random_problem(rng: np.random.Generator, n: int, m: int, decider: int = 0) -> FleetProblem:
    pts = rng.uniform(0, 50, (n, 2))
    task_m = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    starts = rng.uniform(0, 50, (m, 2))
    return FleetProblem(
        task_ids=np.arange(n),
        points=np.arange(n),
        service_s=rng.uniform(30, 300, n),
        inspect_wh=rng.uniform(1, 3, n),
        weight=rng.choice([1.0, 2.0, 4.0], n),
        priority=np.ones(n, dtype=np.intp),
        age_s=rng.uniform(0, 600, n),
        deadline_s=np.full(n, math.inf),
        slot=np.arange(n),
        valid_first=rng.random(n) < 0.7,
        task_m=task_m,
        dock_m=rng.uniform(0, 40, n),
        free_s=rng.choice([0.0, 120.0], m),
        battery_wh=rng.uniform(10, 40, m),
        idle=np.ones(m, dtype=bool),
        start_m=np.linalg.norm(starts[:, None] - pts[None], axis=2),
        decider=decider,
        speed_mps=1.0,
        move_wh_per_m=0.05,
        reserve_wh=8.0,
        w_energy=0.5,
        w_time_per_s=0.5 / 60.0,
    )


def reference_cost(p: FleetProblem, perm) -> tuple[float, int]:
    """Plain-Python list scheduling: the decoder of agents.assignment written out."""
    t = list(p.free_s)
    where = [None] * p.n_robots
    battery = list(p.battery_wh)
    cost, first = 0.0, -1
    for task in perm:
        best = None
        for r in range(p.n_robots):
            d = p.start_m[r, task] if where[r] is None else p.task_m[where[r], task]
            need = p.move_wh_per_m * (d + p.dock_m[task]) + p.inspect_wh[task] + p.reserve_wh
            ok = battery[r] >= need - 1e-12
            if r == p.decider and first < 0 and not p.valid_first[task]:
                ok = False
            finish = t[r] + d / p.speed_mps + p.service_s[task]
            if ok and (best is None or finish < best[0]):
                best = (finish, r, d)
        if best is None:
            cost += INFEASIBLE_WH
            continue
        finish, r, d = best
        energy = p.move_wh_per_m * d + p.inspect_wh[task]
        cost += p.w_energy * energy + p.w_time_per_s * p.weight[task] * (finish + p.age_s[task])
        t[r], where[r], battery[r] = finish, task, battery[r] - energy
        if r == p.decider and first < 0:
            first = task
    return cost, first


@settings(max_examples=40, derandomize=True, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 9), m=st.integers(1, 4))
def test_decoder_matches_the_plain_reference(seed, n, m):
    rng = np.random.default_rng(seed)
    p = random_problem(rng, n, m, decider=int(rng.integers(m)))
    perms = np.array([rng.permutation(n) for _ in range(5)])
    cost, first = FleetEvaluator(p).evaluate(perms)
    for k, perm in enumerate(perms):
        ref_cost, ref_first = reference_cost(p, perm)
        assert cost[k] == pytest.approx(ref_cost, rel=1e-9)
        assert first[k] == ref_first
        if first[k] >= 0:
            assert p.valid_first[first[k]]


def test_plan_lists_every_served_task_once():
    p = random_problem(np.random.default_rng(3), 8, 3)
    routes = FleetEvaluator(p).plan(np.arange(8))
    served = sorted(t for r in routes for t in r)
    assert len(served) == len(set(served)) and set(served) <= set(range(8))


@settings(max_examples=50, derandomize=True, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 12))
def test_order_crossover_and_swap_give_permutations(seed, n):
    rng = np.random.default_rng(seed)
    p1 = np.array([rng.permutation(n) for _ in range(6)])
    p2 = np.array([rng.permutation(n) for _ in range(6)])
    for child in (order_crossover(p1, p2, rng), swap_mutation(p1, 1.0, rng)):
        assert (np.sort(child, axis=1) == np.arange(n)).all()
    same = order_crossover(p1, p1, rng)
    assert (same == p1).all()  # OX of a parent with itself is that parent


def test_station_tables_are_the_planning_distances():
    sc = load_scenario("gas_station")
    station = build_station(sc)
    tables = station_tables(station)
    assert station_tables(station, tables) is tables
    a, b = station.points[3].cell, station.points[17].cell
    assert tables.point_m[3, 17] == pytest.approx(station.distances.distance(a, b))
    assert tables.point_dock_m[17] == pytest.approx(station.dock_distance(b)[0])


def test_busy_robots_start_where_and_when_they_will_be_free():
    sc = with_overrides(load_scenario("gas_station"), **{"tasks.routine_rate_per_min": 1.0})
    sim = Simulation(sc, seed=5)
    greedy = make_policy("greedy", sc)
    checked = 0
    while (d := sim.run_until_decision()) is not None and checked < 30:
        tables = station_tables(sim.station)
        p = build_problem(d, tables, 24)
        for r in sim.robots:
            if r.status.value == "inspecting":
                assert p.free_s[r.id] == pytest.approx(r.service_end_t - sim.now)
                task = sim.tasks[r.task]
                assert (p.start_m[r.id] == tables.point_m[task.point, p.points]).all()
                checked += 1
            elif r.status.value == "idle":
                assert p.free_s[r.id] == 0 and p.idle[r.id]
        sim.answer(d, greedy.act(d))
    assert checked > 0


def test_auction_insertion_end_serves_a_lone_robot_in_candidate_order(tmp_path):
    d = _two_task_decision(tmp_path)
    assert AuctionPolicy(d.sim.scenario, insertion="end").act(d) == 0
    assert AuctionPolicy(d.sim.scenario, insertion="best").act(d) == 1


def test_patrol_shares_split_the_points_into_tours():
    for name in ("gas_station", "pathfinding"):
        station = build_station(load_scenario(name))
        shares = patrol_shares(station, 4)
        flat = sorted(p for s in shares for p in s)
        assert flat == list(range(len(station.points)))
        assert all(len(s) >= len(station.points) // 4 for s in shares)


def test_routing_is_deterministic_and_gives_routes_to_all_tasks():
    sc = with_overrides(load_scenario("gas_station"), **{"tasks.routine_rate_per_min": 1.5})
    sim = Simulation(sc, seed=8)
    greedy = make_policy("greedy", sc)
    solved = 0
    while (d := sim.run_until_decision()) is not None and solved < 5:
        p = build_problem(d, station_tables(sim.station), 24)
        if p.n_tasks >= 4:
            a, b = solve_routes(p), solve_routes(p)
            assert a == b
            assert sorted(t for r in a for t in r) == list(range(p.n_tasks))
            first = a[p.decider]
            assert not first or p.valid_first[first[0]]
            solved += 1
        sim.answer(d, greedy.act(d))
    assert solved == 5


def test_ly_scores_all_actions_over_one_interval(tmp_path):
    d = _two_task_decision(tmp_path)
    ly = LyapunovPolicy(d.sim.scenario)
    ly.reset(0)
    rewards = ly.rewards(d, d.valid_actions())
    assert set(rewards) == set(d.valid_actions())
    assert all(math.isfinite(r) for r in rewards.values())
    ends = {ly._run(d, a, d.t + 300.0, True)[0].now for a in d.valid_actions()}
    assert len(ends) > 1  # own intervals differ; the scores above use the earliest for all
