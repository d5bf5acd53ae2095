"""The scale family (yard512, yard256) and the station's fields on demand."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from desim.load import offered_load
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.station import build_station

ROOT = Path(__file__).resolve().parents[2]


def test_station_build_computes_no_field_until_one_is_asked_for():
    st = build_station(load_scenario("gas_station"))
    assert len(st.distances) == 0
    st.dock_distance(st.points[0].cell)
    assert len(st.distances) == len(st.docks)  # the nearest-dock table reads every dock


def test_nearest_dock_table_equals_comparing_every_dock_field():
    st = build_station(load_scenario("gas_station_complex"))
    grid = st.grid
    fields = [st.distances.field(d) for d in st.docks]
    rng = np.random.default_rng(0)
    free = np.argwhere(grid.passable)
    cells = [tuple(map(int, free[i])) for i in rng.choice(len(free), 300, replace=False)]
    cells += [p.cell for p in st.points] + list(st.docks)
    blocked = np.argwhere(~grid.passable)
    cells += [tuple(map(int, blocked[0]))]
    for cell in cells:
        best = (np.inf, -1)
        for i, f in enumerate(fields):
            if f[cell] < best[0]:
                best = (float(f[cell]), i)
        assert st.dock_distance(cell) == best


def test_the_budget_comes_from_the_scenario():
    sc = with_overrides(load_scenario("tiny"), **{"station.field_cache_mib": 0.0001})
    st = build_station(sc)
    assert st.distances.budget_bytes == 104  # under two fields of tiny (96 cells)
    run = Simulation(sc, seed=1, station=st)
    policy = make_policy("greedy", sc)
    policy.reset(1)
    run.run(policy)
    assert len(st.distances) == 1 and st.distances.evictions > 0
    ref = Simulation(load_scenario("tiny"), seed=1)
    policy.reset(1)
    ref.run(policy)
    assert run.recorder.digest() == ref.recorder.digest()  # eviction changes no value


def test_generator_reproduces_the_shipped_scale_files():
    out = subprocess.run(
        [sys.executable, "tools/make_scale.py", "--check"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_yard512_is_a_512_map_with_1000_points_and_40_docks():
    sc = load_scenario("yard512")
    assert (sc.robots.count, sc.station.n_points, sc.station.n_docks) == (100, 1000, 40)
    assert sc.tasks.routine_rate_per_min == 7.5
    st = build_station(sc)
    assert st.grid.shape == (512, 512)
    assert len(st.points) == 1000 and len(st.docks) == 40
    assert len({p.cell for p in st.points} | set(st.docks)) == 1040
    assert len(st.distances) == 0


@pytest.mark.slow
def test_yard512_one_hour_greedy_run():
    """One simulated hour of the 100-robot yard: work gets done, every robot moves, the
    fields stay within the budget, and the run repeats to the same digest."""
    sc = with_overrides(load_scenario("yard512"), **{"horizon.horizon_slots": 60})
    digests = []
    for _ in range(2):
        st = build_station(sc)
        sim = Simulation(sc, seed=1, station=st)
        policy = make_policy("greedy", sc)
        policy.reset(1)
        sim.run(policy)
        m = sim.metrics()
        assert m["completed"] > 200
        assert all(r.distance_m > 0 for r in sim.robots)
        assert st.distances.nbytes <= st.distances.budget_bytes
        digests.append(sim.recorder.digest())
    assert digests[0] == digests[1]
    rho = offered_load(sc, st).rho
    assert 0.9 < rho < 1.6
