"""Pure frame logic: positions along paths, colours by state, ghosts beyond a threshold,
picking, and replayed frames equal to live ones (docs/ARCHITECTURE.md habit 13)."""

from __future__ import annotations

import bisect
import math

import numpy as np
import pytest

from desim.cli import main as desim_main
from desim.records import Status
from desim.scenario import load_scenario, with_overrides
from desim.station import build_station
from desim.trace import LegEnd, LegStart, RunStart, TaskArrived
from planning import Path
from tests.desim.helpers import corridor_scenario
from web_viewer.frames import (
    ALARM_COLOR,
    LATE_COLOR,
    OKABE_ITO,
    ROBOT_COLORS,
    RobotFrame,
    TaskFrame,
    battery_color,
    ghosts_beyond,
    marker_scale,
    nearest_point,
    ray_to_ground,
    remaining_path,
    stack_slots,
    task_color,
)
from web_viewer.live import LiveRunner
from web_viewer.timeline import TraceTimeline


def _task(state="waiting", priority=1, emergent=False, late=False, point=0, tid=0):
    return TaskFrame(tid, point, 0.5, 0.5, priority, emergent, state, late, None)


# ---------------------------------------------------------------------- positions
def test_remaining_path_starts_where_the_robot_is_and_keeps_the_later_corners():
    path = Path.from_waypoints([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)])
    assert remaining_path(path, 1.5) == ((1.5, 0.0), (2.0, 0.0), (2.0, 2.0))
    assert remaining_path(path, 2.0) == ((2.0, 0.0), (2.0, 2.0))
    assert remaining_path(path, 3.0) == ((2.0, 1.0), (2.0, 2.0))
    assert remaining_path(path, 4.0) == ()


def test_a_live_robot_is_placed_by_speed_times_time_along_its_leg(tmp_path):
    sc = corridor_scenario(tmp_path)
    runner = LiveRunner(sc, "greedy", 1)
    runner.plant.add_task(0, "gauge_reading")
    runner.step_to(0.0)  # the decision at t = 0 sends the robot down the corridor
    seen = []
    for t in (1.0, 2.5, 4.0, 6.5):
        runner.step_to(t)
        (robot,) = runner.frame().robots
        assert robot.status == Status.TRAVELLING.value and robot.task == 0
        seen.append(robot.x)
        record = runner.plant.robots[0]
        expected = 1.5 + record.leg_speed_mps * t  # dock centre x = 1.5, heading east
        assert robot.x == pytest.approx(expected, abs=1e-9) and robot.y == pytest.approx(1.5)
        assert robot.heading == pytest.approx(0.0)
        assert robot.path[0] == (robot.x, robot.y) and robot.path[-1] == (8.5, 1.5)
    assert seen == sorted(seen)
    runner.step_to(9.0)
    (robot,) = runner.frame().robots
    assert robot.status == Status.INSPECTING.value and (robot.x, robot.y) == (8.5, 1.5)
    assert robot.path == () and robot.heading is None


def test_a_replayed_leg_is_interpolated_between_its_records():
    sc = load_scenario("tiny")
    station = build_station(sc)
    start = RunStart(0.0, "tiny", 0, 1, 3, 1200.0, 60.0, 60.0, 1.0, 1.0, 1.0, 1.0, True)
    events = [
        start,
        TaskArrived(5.0, 0, 0, "gauge_reading", 1, 60.0, None, False),
        LegStart(10.0, 0, 0, "task", 4.0, 1.0, 14.0, ((1.5, 1.5), (5.5, 1.5))),
        LegEnd(14.0, 0, 0, 5.5, 1.5, 4.0, 0.4, False),
    ]
    timeline = TraceTimeline(events, station, sc)
    cap, initial = sc.robots.battery_wh, sc.robots.battery_wh * sc.robots.initial_battery_frac
    at_12 = timeline.frame_at(12.0).robots[0]
    assert (at_12.x, at_12.y) == pytest.approx((3.5, 1.5)) and at_12.status == "travelling"
    assert at_12.path == ((3.5, 1.5), (5.5, 1.5))
    assert at_12.battery_frac * cap == pytest.approx(initial - 0.2)  # half the leg's 0.4 Wh
    at_20 = timeline.frame_at(20.0).robots[0]
    assert (at_20.x, at_20.y) == (5.5, 1.5) and at_20.heading is None
    before = timeline.frame_at(8.0).robots[0]
    assert (before.x, before.y) == station.grid.cell_center_xy(station.docks[0])
    # the task is in the frame from just after its arrival, stamped exactly t: not yet
    assert [t.id for t in timeline.frame_at(5.0).tasks] == []
    assert [t.id for t in timeline.frame_at(5.001).tasks] == [0]


# ---------------------------------------------------------------------- colours and sizes
def test_task_colours_tell_state_priority_alarms_and_lateness_apart():
    waiting, assigned, serving = (
        task_color(_task(state), levels=3) for state in ("waiting", "assigned", "in_service")
    )
    assert len({waiting, assigned, serving}) == 3
    low, high = task_color(_task(priority=1), 3), task_color(_task(priority=2), 3)
    # routine: white for the lowest priority, reddish purple for the highest
    assert low == (255, 255, 255) and high == OKABE_ITO["reddish purple"]
    assert task_color(_task(priority=3, emergent=True), 3) == ALARM_COLOR
    for state in ("waiting", "assigned", "in_service"):
        assert task_color(_task(state, late=True), 3) == LATE_COLOR
        assert task_color(_task(state, emergent=True, late=True), 3) == LATE_COLOR


def test_alarms_pulse_and_routine_markers_do_not():
    routine = {marker_scale(_task(), phase) for phase in np.linspace(0, 0.8, 9)}
    assert routine == {1.0}
    alarm = [marker_scale(_task(emergent=True), phase) for phase in np.linspace(0, 0.8, 9)]
    assert max(alarm) - min(alarm) > 0.5
    assert marker_scale(_task("in_service"), 0.0) < marker_scale(_task("assigned"), 0.0) < 1.0


def test_status_and_battery_colours():
    assert set(ROBOT_COLORS) == {s.value for s in Status}
    assert len(set(ROBOT_COLORS.values())) == len(Status)
    empty, full = battery_color(0.0), battery_color(1.0)
    assert empty[0] > empty[1] and full[1] > full[0]
    assert battery_color(-1.0) == empty and battery_color(2.0) == full


def test_tasks_at_one_point_stack_by_id():
    tasks = [_task(point=p, tid=i) for i, p in enumerate((3, 5, 3, 3, 5))]
    assert [t.slot for t in stack_slots(tasks)] == [0, 0, 1, 2, 1]


# ---------------------------------------------------------------------- ghosts
def _robot(rid, x, y):
    return RobotFrame(rid, x, y, None, "idle", 1.0, None)


@pytest.mark.parametrize(
    ("gap", "threshold", "shown"), [(0.4, 0.5, False), (0.6, 0.5, True), (0.6, 1.0, False)]
)
def test_a_ghost_shows_only_beyond_the_threshold(gap, threshold, shown):
    real = (_robot(0, 10.0, 10.0), _robot(1, 20.0, 20.0))
    believed = (_robot(0, 10.0 + gap, 10.0), _robot(1, 20.0, 20.0))
    ghosts = ghosts_beyond(real, believed, threshold)
    assert [g.robot for g in ghosts] == ([0] if shown else [])
    if shown:
        assert ghosts[0].error_m == pytest.approx(gap) and ghosts[0].x == pytest.approx(10 + gap)


def test_a_miscalibrated_twin_shows_ghosts_that_a_large_threshold_hides():
    sc = with_overrides(
        load_scenario("gas_station"),
        **{"noise.speed_bias": 0.3, "twin.sync_s": 600.0, "twin.calibrate": False},
    )
    runner = LiveRunner(sc, "greedy", 2, ghost_threshold_m=0.5)
    worst, shown = 0.0, 0
    for k in range(1, 80):
        runner.step_to(60.0 * k)
        frame = runner.frame()
        shown += len(frame.ghosts)
        worst = max([worst, *(g.error_m for g in frame.ghosts)])
        assert all(g.error_m > 0.5 for g in frame.ghosts)
    assert shown > 0 and worst > 2.0
    runner.set_ghost_threshold(1e6)
    runner.drain()
    assert runner.frame().ghosts == ()


# ---------------------------------------------------------------------- picking
def test_a_click_ray_meets_the_ground_and_picks_the_nearest_point():
    assert ray_to_ground((10.0, 5.0, 20.0), (0.0, 0.5, -1.0)) == pytest.approx((10.0, 15.0))
    assert ray_to_ground((0.0, 0.0, 5.0), (1.0, 0.0, 0.0)) is None  # parallel
    assert ray_to_ground((0.0, 0.0, 5.0), (0.0, 0.0, 1.0)) is None  # looking up
    points = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    assert nearest_point(points, 9.0, 1.0) == 1
    assert nearest_point(points, 5.0, 5.0, max_m=4.0) is None


# ---------------------------------------------------------------------- replay = live
@pytest.mark.parametrize(
    ("name", "seed", "horizon_slots", "step_s"),
    [("tiny", 3, 20, 3.71), ("gas_station", 1, 90, 17.31)],
)
def test_replay_at_t_equals_the_live_run_stopped_at_t(
    tmp_path, capsys, name, seed, horizon_slots, step_s
):
    trace = tmp_path / "run.jsonl"
    sc = with_overrides(load_scenario(name), **{"horizon.horizon_slots": horizon_slots})
    args = ["--scenario", name, "--seed", str(seed), "--horizon-slots", str(horizon_slots)]
    assert desim_main([*args, "--policy", "greedy", "--twin", "--trace", str(trace), "--json"]) == 0
    capsys.readouterr()
    station = build_station(sc)
    timeline = TraceTimeline.from_file(str(trace), station, sc)
    runner = LiveRunner(sc, "greedy", seed, station=station)
    stamps = [ev.t for ev in timeline.events]
    compared, moving = 0, 0
    t = 0.0
    while t < timeline.t_end:
        t += step_s
        i = bisect.bisect_left(stamps, t)
        if min(abs(stamps[j] - t) for j in (i - 1, i) if 0 <= j < len(stamps)) < 0.01:
            continue  # within the trace's millisecond rounding of a record
        runner.step_to(t)
        live, replay = runner.frame(), timeline.frame_at(t)
        assert live.t == pytest.approx(replay.t) and live.finished == replay.finished
        for a, b in zip(live.robots, replay.robots, strict=True):
            assert (a.status, a.task) == (b.status, b.task), t
            assert math.hypot(a.x - b.x, a.y - b.y) < 1e-2, t
            assert a.battery_frac == pytest.approx(b.battery_frac, abs=1e-3), t
            assert len(a.path) == len(b.path), t
            assert np.allclose(a.path, b.path, atol=1e-2) if a.path else True
            moving += a.path != ()
        assert [(k.id, k.point, k.state, k.late, k.robot, k.slot) for k in live.tasks] == [
            (k.id, k.point, k.state, k.late, k.robot, k.slot) for k in replay.tasks
        ], t
        ma, mb = live.metrics, replay.metrics
        assert (ma.queue, ma.backlog, ma.generated, ma.completed) == (
            mb.queue,
            mb.backlog,
            mb.generated,
            mb.completed,
        ), t
        for key in ("completion_pct", "mean_wait_min", "energy_wh", "cost", "deficit_wh"):
            expected = pytest.approx(getattr(mb, key), abs=1e-3, nan_ok=True)
            assert getattr(ma, key) == expected, (t, key)
        compared += 1
    assert compared > 50 and moving > 5
