"""The scale family (yard512, yard256) and the station's fields on demand."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from desim.offered_load import offered_load
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation
from desim.station import build_station
from planning import kernels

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


def _digest(sc, field_store) -> tuple[str, int, int]:
    st = build_station(sc, field_store=field_store)
    sim = Simulation(sc, seed=1, station=st)
    policy = make_policy("greedy", sc)
    policy.reset(1)
    sim.run(policy)
    return sim.recorder.digest(), st.distances.computed, st.distances.loaded


@pytest.mark.skipif(not kernels.NUMBA, reason="the store keeps descent codes")
def test_traces_are_the_same_with_the_field_store_off_cold_warm_or_damaged(tmp_path):
    sc = load_scenario("gas_station")
    off, computed, _ = _digest(sc, None)
    cold = _digest(sc, str(tmp_path))
    warm = _digest(sc, str(tmp_path))
    assert cold == (off, computed, 0)
    assert warm == (off, 0, computed)
    files = sorted(tmp_path.rglob("*.gwf"))
    assert len(files) == computed
    files[0].write_bytes(files[0].read_bytes()[:-7])  # a truncated file: refused, recomputed
    assert _digest(sc, str(tmp_path)) == (off, 1, computed - 1)
    assert _digest(sc, "off") == (off, computed, 0)


def test_an_empty_field_store_path_is_refused_not_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for blank in ("", "  "):
        with pytest.raises(ValueError, match="field_store: an empty path"):
            build_station(load_scenario("gas_station"), field_store=blank)
    assert list(tmp_path.iterdir()) == []


def test_the_default_field_store_is_for_large_maps_only():
    assert build_station(load_scenario("gas_station")).distances.store is None
    store = build_station(load_scenario("yard256")).distances.store
    assert store is not None and Path.home() not in store.root.resolve().parents  # conftest


@pytest.mark.skipif(not kernels.NUMBA, reason="the store keeps descent codes")
def test_the_command_line_takes_a_field_store(tmp_path, capsys, monkeypatch):
    from desim import cli
    from planning.fieldstore import ENV_STORE

    monkeypatch.setenv(ENV_STORE, "off")  # restored after the test (the command sets it)
    argv = ["--scenario", "yard256", "--horizon-slots", "3", "--json"]
    digests = []
    for store in ("off", str(tmp_path), str(tmp_path)):
        assert cli.main([*argv, "--field-store", store]) == 0
        digests.append(json.loads(capsys.readouterr().out)["digest"])
    assert digests[0] == digests[1] == digests[2]
    assert list(tmp_path.rglob("*.gwf"))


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
def test_yard512_one_hour_greedy_run(tmp_path):
    """One simulated hour of the 100-robot yard: work gets done, every robot moves, the
    fields stay within the budget, and the run repeats to the same digest with the field
    store off, cold (fields computed and written) and warm (fields loaded)."""
    sc = with_overrides(load_scenario("yard512"), **{"horizon.horizon_slots": 60})
    digests = []
    for store in ("off", str(tmp_path), str(tmp_path)):
        st = build_station(sc, field_store=store)
        sim = Simulation(sc, seed=1, station=st)
        policy = make_policy("greedy", sc)
        policy.reset(1)
        sim.run(policy)
        m = sim.metrics()
        assert m.completed > 200
        assert all(r.distance_m > 0 for r in sim.robots)
        assert st.distances.nbytes <= st.distances.budget_bytes
        digests.append(sim.recorder.digest())
        if store != "off":
            assert st.distances.store is not None
            assert (st.distances.computed == 0) == (len(digests) == 3)  # warm: none computed
    assert digests[0] == digests[1] == digests[2]
    rho = offered_load(sc, st).rho
    assert 0.9 < rho < 1.6
