"""The inspection plan as routine tasks (desim.fleet.plan): rounds, allowed hours, overrides,
one-line errors, and a master whose routine tasks are the plan's, also across a restart.
Without a broker (the Loopback); the plan over Mosquitto is in test_site.py."""

from __future__ import annotations

import pytest

from desim.fleet.common import TaskSchedule, agv_serials
from desim.fleet.fleetfile import PlanEntry
from desim.fleet.loopback import Loopback
from desim.fleet.master import MasterCore
from desim.fleet.plan import PlanError, PlanSchedule, load_plan, plan_digest, use_plan
from desim.fleet.store import MasterStore, StoreError, identity_of, restore
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides, with_run_options
from desim.station import build_station

H = 3600.0


@pytest.fixture(scope="module")
def sc():
    return load_scenario("gas_station")


@pytest.fixture(scope="module")
def station(sc):
    return build_station(sc)


def _e(**kw) -> PlanEntry:
    return PlanEntry(**kw)


def test_rounds_at_each_multiple_of_the_interval_with_the_next_round_as_deadline(sc, station):
    plan = PlanSchedule([_e(point=3, interval_h=1.0)], sc, station)
    rounds = plan.advance(2.5 * H)
    assert [(r.t, r.round, r.deadline_t) for r in rounds] == [
        (0, 0, H),
        (H, 1, 2 * H),
        (2 * H, 2, 3 * H),
    ]
    kind = station.points[3].task_kinds[0]
    spec = sc.tasks.kinds[kind]
    assert {(r.point, r.task_kind, r.priority, r.service_s) for r in rounds} == {
        (3, kind, spec.priority, spec.service_s)
    }
    assert plan.advance(2.9 * H) == []  # nothing taken twice
    assert [r.round for r in plan.advance(3 * H)] == [3]


def test_an_equipment_entry_covers_its_points_and_a_point_entry_overrides_it(sc, station):
    comp = [p.id for p in station.points if p.equipment == "compressor"]
    plan = PlanSchedule(
        [
            _e(equipment="compressor", interval_h=2.0, kind="thermal_scan", priority=3),
            _e(point=comp[0], interval_h=0.5, kind="thermal_scan", service_s=99.0),
        ],
        sc,
        station,
    )
    first = plan.advance(0.0)
    assert sorted(r.point for r in first) == comp
    by_point = {r.point: r for r in first}
    assert by_point[comp[0]].service_s == 99.0 and by_point[comp[0]].entry == 1
    assert by_point[comp[0]].priority == sc.tasks.kinds["thermal_scan"].priority
    assert all(by_point[p].priority == 3 and by_point[p].entry == 0 for p in comp[1:])
    nxt = plan.advance(1.0 * H)
    assert [r.point for r in nxt] == [comp[0], comp[0]]  # every half hour: 0.5 h and 1 h


def test_rounds_outside_the_allowed_hours_wait_for_the_window_and_coalesce(sc, station):
    # every 4 h, allowed 06:00-22:00 UTC, the epoch at midnight: due 0 h and 4 h are released
    # at 6 h as one task (round 1); then 8, 12, 16, 20; the next morning's one stands for 24 h
    # and 28 h (round 7)
    plan = PlanSchedule([_e(point=0, interval_h=4.0, hours=((6.0, 22.0),))], sc, station)
    got = [(r.t / H, r.round, r.deadline_t / H) for r in plan.advance(31 * H)]
    assert got == [(6, 1, 8), (8, 2, 12), (12, 3, 16), (16, 4, 20), (20, 5, 30), (30, 7, 32)]
    # the day's start is the epoch's UTC time of day: an epoch at 05:00 puts the window at 1 h
    late = PlanSchedule([_e(point=0, interval_h=4.0, hours=((6.0, 22.0),))], sc, station, 5 * H)
    assert [(r.t / H, r.round) for r in late.advance(5 * H)] == [(1, 0), (4, 1)]


def test_a_plan_names_what_the_station_and_scenario_have_or_says_what_not(sc, station):
    cases = [
        ([_e(point=999, interval_h=1)], "plan.0.point: 999: no such inspection point"),
        (
            [_e(equipment="boiler", interval_h=1)],
            "plan.0.equipment: no point of equipment 'boiler'",
        ),
        ([_e(point=43, interval_h=1, kind="valve_check")], "plan.0.kind: point 43 (control_room)"),
        ([_e(point=1, interval_h=1, kind="nope")], "plan.0.kind: 'nope' is not a routine task"),
        ([_e(point=1, interval_h=1, priority=7)], "plan.0.priority: 7 is not in 1..3"),
        (
            [_e(point=1, interval_h=1), _e(point=1, interval_h=2)],
            "plan.1: point 1 'gauge_reading' is planned by plan.0 already",
        ),
    ]
    for entries, needle in cases:
        with pytest.raises(PlanError) as err:
            PlanSchedule(entries, sc, station)
        assert needle in str(err.value) and "\n" not in str(err.value), str(err.value)


def test_load_plan_reads_plan_tables_and_refuses_anything_else(tmp_path):
    p = tmp_path / "plan.toml"
    p.write_text('[[plan]]\nequipment = "valve"\ninterval_h = 8\nhours = [[6, 18]]\n')
    (entry,) = load_plan(p)
    assert entry.equipment == "valve" and entry.hours == ((6.0, 18.0),)
    for text, needle in [
        ('map_id = "x"\n[[plan]]\npoint = 1\ninterval_h = 1\n', "field 'map_id': unknown field"),
        ("[[plan]]\npoint = 1\ninterval_h = -1\n", "field 'plan.0.interval_h'"),
        ("[[plan]]\npoint = 1\nequipment = 'valve'\ninterval_h = 1\n", "exactly one of"),
        ("x = [", "not valid TOML"),
        ("", "no [[plan]] entries"),
    ]:
        p.write_text(text)
        with pytest.raises(PlanError) as err:
            load_plan(p)
        assert needle in str(err.value) and str(err.value).startswith("--plan: "), str(err.value)
    with pytest.raises(PlanError, match="file not found"):
        load_plan(tmp_path / "missing.toml")


def _plan_run(sc):
    return with_overrides(
        with_run_options(sc, horizon_slots=30), **{"tasks.emergent.rate_per_min": 0.0}
    )


def test_a_master_with_a_plan_takes_its_routine_tasks_from_it_and_none_from_poisson(sc):
    run = _plan_run(sc)
    loop = Loopback(run, "greedy", 1)
    assert isinstance(loop.master.schedule, TaskSchedule)  # no plan: the Poisson emulation
    entries = [_e(point=p, interval_h=0.25, kind="gauge_reading") for p in (1, 2, 4)]
    use_plan(loop.master, entries)
    loop.run(run.horizon.horizon_s, dt=2.0)
    s = loop.master.summary()
    rounds = PlanSchedule(entries, run, loop.master.station).advance(loop.master.now)
    assert s["generated"] == len(rounds) == 3 * (1 + int(loop.master.now // 900)), s
    assert s["completed"] >= len(rounds) - 3 and s["accounted"], s
    assert {t.point for t in loop.master.tasks.values()} <= {1, 2, 4}


def test_a_restart_neither_repeats_nor_loses_a_round(sc, tmp_path):
    run = _plan_run(sc)
    entries = [_e(equipment="meter", interval_h=0.2, kind="valve_check")]
    ident = identity_of(run, 1, "greedy", agv_serials(4), plan=plan_digest(entries))
    loop = Loopback(run, "greedy", 1)
    use_plan(loop.master, entries)
    store = MasterStore(tmp_path / "m.sqlite", ident)
    for _ in range(700):  # 1400 s: rounds at 0, 720 s (and the one at 1440 s not yet)
        loop.step(2.0)
        store.commit(loop.master, full=False)
    taken = loop.master.counts["generated"]
    assert taken == 4 * 2
    fresh = MasterCore(run, make_policy("greedy", run), 1, loop.clock, station=build_station(run))
    use_plan(fresh, entries)
    restore(fresh, store.load())
    assert fresh.counts["generated"] == taken  # nothing repeated by the replay
    assert [r.round for r in fresh.schedule.advance(1439.0)] == []
    assert [r.round for r in fresh.schedule.advance(1440.0)] == [2] * 4  # nothing lost
    store.close()
    # a store of the same run without the plan (or with another plan) is refused
    for other in (None, plan_digest([_e(equipment="meter", interval_h=0.3)])):
        with pytest.raises(StoreError, match="plan"):
            MasterStore(tmp_path / "m.sqlite", identity_of(run, 1, "greedy", agv_serials(4), other))


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        (None, "--plan: "),
        ("[[plan]]\npoint = 999\ninterval_h = 1\n", "plan.0.point: 999: no such inspection point"),
    ],
)
def test_a_bad_plan_on_the_command_line_is_one_error_line_and_exit_2(tmp_path, text, needle):
    import subprocess
    import sys

    from tests.desim.fleet.test_bus import _env

    path = tmp_path / "plan.toml"
    if text is not None:
        path.write_text(text)
    r = subprocess.run(
        [sys.executable, "-m", "desim.fleet", "master", "--broker", "mqtt://127.0.0.1:1",
         "--scenario", "gas_station", "--store", "off", "--plan", str(path)],
        capture_output=True, text=True, env=_env(), timeout=120,
    )  # fmt: skip
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr[-800:]
    assert "Traceback" not in r.stderr


def test_the_plan_comes_from_plan_file_or_the_fleet_file_not_both(tmp_path, sc, station):
    from desim.fleet.fleetfile import parse_fleet
    from desim.fleet.plan import choose_plan

    fleet = parse_fleet(
        {"agvs": [{"manufacturer": "acme", "serial_number": "A1"}],
         "plan": [{"equipment": "tank", "interval_h": 6.0}]},
        "fleet.toml",
    )  # fmt: skip
    entries, source = choose_plan(None, fleet)
    assert entries == fleet.plan and source == "fleet.toml: plan"
    assert choose_plan(None, None) == ((), "plan")
    p = tmp_path / "plan.toml"
    p.write_text("[[plan]]\npoint = 1\ninterval_h = 1\n")
    assert choose_plan(p, None)[0][0].point == 1
    with pytest.raises(PlanError, match="has a \\[\\[plan\\]\\] too"):
        choose_plan(p, fleet)
    with pytest.raises(PlanError, match="^fleet.toml: plan.0.kind"):
        PlanSchedule(
            [PlanEntry(equipment="tank", interval_h=1.0, kind="leak_sniffing")],
            sc,
            station,
            source=choose_plan(None, fleet)[1],
        )
