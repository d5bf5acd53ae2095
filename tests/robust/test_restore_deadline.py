"""Defect 1 of issue 15: a snapshot with an open task already past its deadline (drop_late)
restores, forks and syncs; the restored plant continues exactly like the original."""

from __future__ import annotations

import subprocess
import sys

from desim.policy import make_policy
from desim.scenario import load_scenario
from desim.sim import Simulation
from tests.desim.helpers import tiny
from tests.desim.test_snapshot import check_snapshot_at

LATE = {"tasks.drop_late": True, "tasks.routine_deadline_s": 60.0}


def test_restore_with_an_open_task_past_its_deadline_continues_identically():
    sc = tiny(**LATE)
    sim = check_snapshot_at(sc, 1, 390.0)
    assert sim.finished


def test_the_snapshot_really_holds_a_task_past_its_deadline():
    sc = tiny(**LATE)
    sim = Simulation(sc, seed=1)
    pol = make_policy("greedy", sc)
    pol.reset(1)
    sim.advance(390.0, pol)
    late = [t for t in sim.snapshot().tasks if t.deadline_t is not None and t.deadline_t < 390.0]
    assert late, "the scenario no longer reproduces the defect"
    fork = sim.fork()
    fork.run(make_policy("greedy", sc))
    assert fork.finished


def test_ly_and_twin_run_with_drop_late():
    sc = tiny(**LATE, **{"horizon.horizon_slots": 12})
    sim = Simulation(sc, seed=1)
    ly = make_policy("ly", sc)
    ly.reset(1)
    sim.run(ly)
    assert sim.finished


def test_twin_command_runs_with_drop_late(tmp_path):
    path = tmp_path / "late.toml"
    base = load_scenario("tiny")
    text = (
        f'name = "late"\nseed = 1\n[station]\nlayout = "{base.resolve("tiny.txt", "layouts")}"\n'
        "[robots]\ncount = 2\nbattery_wh = 60.0\ninitial_battery_frac = 0.8\n"
        "[tasks]\nroutine_rate_per_min = 0.5\ncandidates = 4\ndrop_late = true\n"
        "routine_deadline_s = 60.0\n"
        "[tasks.kinds.gauge_reading]\nservice_s = 60.0\ninspect_wh = 1.0\n"
        "[horizon]\nslot_s = 60.0\nhorizon_slots = 20\n"
    )
    path.write_text(text)
    out = subprocess.run(
        [sys.executable, "-m", "desim.scenario", "--scenario", str(path), "--twin", "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    assert "Traceback" not in out.stderr
