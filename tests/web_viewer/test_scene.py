"""The viser shell on a real server (no browser): frames of a large fleet update existing
handles, task markers outgrow their capacity, layers toggle, panel controls reach the plant."""

from __future__ import annotations

import re
import time
from types import SimpleNamespace

import numpy as np
import pytest

from desim.scenario import load_scenario, with_overrides
from desim.station import build_station
from desim.trace import TaskArrived
from web_viewer.app import LiveViewer, ReplayViewer
from web_viewer.cli import load_timeline
from web_viewer.frames import Frame, RobotFrame, TaskFrame
from web_viewer.live import LiveRunner


@pytest.fixture
def viewer():
    sc = with_overrides(load_scenario("gas_station"), **{"robots.count": 50})
    view = LiveViewer(LiveRunner(sc, "greedy", 1, speed=60.0), "127.0.0.1", 0)
    yield view
    view.stop()


def _big_frame(n_robots: int, n_tasks: int, points: int) -> Frame:
    robots = tuple(
        RobotFrame(i, 5.0 + i, 10.0, 0.3, "travelling", 0.5, i, ((5.0 + i, 10.0), (30.0, 40.0)))
        for i in range(n_robots)
    )
    tasks = tuple(
        TaskFrame(
            k,
            k % points,
            20.0,
            20.0,
            1 + k % 3,
            k % 3 == 2,
            "waiting",
            k % 5 == 0,
            None,
            k // points,
        )
        for k in range(n_tasks)
    )
    return Frame(100.0, robots, tasks)


def test_frames_update_existing_handles_and_markers_grow_past_capacity(viewer):
    scene = viewer.scene
    bodies = scene._body
    frame = _big_frame(50, 300, len(viewer.layout.points))
    scene.apply(frame)
    assert scene._body is bodies  # updated in place, not re-created
    assert scene._task_capacity >= 300
    positions = np.asarray(scene._tasks.batched_positions)
    assert positions.shape == (scene._task_capacity, 3)
    assert (np.asarray(scene._tasks.batched_scales)[:300] > 0).all()
    assert (np.asarray(scene._tasks.batched_scales)[300:] == 0).all()  # parked
    body = np.asarray(bodies.batched_positions)
    x, y, _ = viewer.layout.to_world(5.0, 10.0)
    assert body[0][:2] == pytest.approx((x, y))
    scene.apply(_big_frame(50, 3, len(viewer.layout.points)))
    assert (np.asarray(scene._tasks.batched_scales)[3:] == 0).all()
    assert scene.applied == 2


def test_layers_toggle_their_nodes(viewer):
    viewer.scene.set_layer("tasks", False)
    assert not viewer.scene._tasks.visible
    viewer.scene.set_layer("tasks", True)
    assert viewer.scene._tasks.visible
    viewer.scene.set_layer("station", False)
    assert all(not node.visible for node in viewer.scene._layer_nodes["station"])


def test_panel_alarm_and_allocator_controls_reach_the_plant(viewer):
    runner = viewer.runner
    arrived: list[TaskArrived] = []
    runner.recorder.listen(lambda ev: arrived.append(ev) if isinstance(ev, TaskArrived) else None)
    viewer.start()
    viewer.panel.on_alarm(7)
    deadline = time.monotonic() + 10
    while "alarm task" not in viewer.panel.alarm_note.content and time.monotonic() < deadline:
        time.sleep(0.05)
    note = re.fullmatch(
        r"alarm task (\d+) at p7 \w+, t = \d+:\d\d:\d\d", viewer.panel.alarm_note.content
    )
    assert note, viewer.panel.alarm_note.content
    task_id = int(note.group(1))
    # the plant recorded the arrival of exactly that task: an emergent one at point 7
    mine = [ev for ev in arrived if ev.task == task_id]
    assert len(mine) == 1
    assert mine[0].emergent and mine[0].point == 7 and mine[0].task_kind == "alarm"
    viewer.panel.on_policy("random")
    deadline = time.monotonic() + 10
    while runner.policy_name != "random" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert runner.policy_name == "random" and "random" in viewer.panel.policy_note.content


def test_clicking_the_map_picks_the_nearest_inspection_point(viewer):
    viewer.panel.pick.value = True
    assert viewer._click_cb is not None
    wx, wy = viewer.layout.points[5]
    viewer._click_cb(
        SimpleNamespace(ray_origin=(wx, wy - 10.0, 10.0), ray_direction=(0.0, 1.0, -1.0))
    )
    assert viewer.panel.selected_point() == 5
    assert viewer.scene._selection.visible
    viewer.panel.pick.value = False
    assert viewer._click_cb is None


def test_a_click_on_the_map_names_the_nearest_inspection_point(viewer):
    wx, wy = viewer.layout.points[5]
    viewer._name_cb(
        SimpleNamespace(ray_origin=(wx, wy - 10.0, 10.0), ray_direction=(0.0, 1.0, -1.0))
    )
    named = viewer.scene._named
    assert named.visible and named.text == viewer.layout.point_labels[5]
    viewer._name_cb(  # far from every point: no name
        SimpleNamespace(ray_origin=(-500.0, -500.0, 10.0), ray_direction=(0.0, 0.0, -1.0))
    )
    assert not named.visible
    viewer.panel.pick.value = True  # picking for an alarm: the pick names it, not this
    viewer._name_cb(
        SimpleNamespace(ray_origin=(wx, wy - 10.0, 10.0), ray_direction=(0.0, 1.0, -1.0))
    )
    assert not named.visible


def test_the_replay_viewer_draws_any_time_of_a_trace(tmp_path, capsys):
    from desim.cli import main as desim_main

    trace = tmp_path / "run.jsonl"
    assert desim_main(["--scenario", "tiny", "--seed", "4", "--trace", str(trace), "--json"]) == 0
    capsys.readouterr()
    timeline = load_timeline(str(trace), None)
    assert timeline.station.source == build_station(load_scenario("tiny")).source
    replay = ReplayViewer(timeline, "127.0.0.1", 0)
    try:
        late = replay.show(900.0)
        early = replay.show(30.0)  # back in time: the metrics fold restarts
        assert late.t == 900.0 and early.t == 30.0
        assert early.metrics.generated <= late.metrics.generated
        assert replay.panel.time.value == 30.0
        replay.start()
        time.sleep(0.5)
        assert replay.frames_shown > 3 and replay.t > timeline.t_start  # playing
    finally:
        replay.stop()


def test_console_actions_acknowledge_save_and_restart_through_the_viewer(tmp_path):
    sc = with_overrides(load_scenario("gas_station"), **{"horizon.horizon_slots": 10})
    runner = LiveRunner(sc, "greedy", 2, speed=600.0)
    view = LiveViewer(runner, "127.0.0.1", 0, save_dir=tmp_path / "saved")
    try:
        view.start()
        task = runner.raise_alarm(5).result(timeout=10)

        def wait(predicate, what: str) -> None:
            deadline = time.monotonic() + 30
            while not predicate() and time.monotonic() < deadline:
                time.sleep(0.05)
            assert predicate(), what

        wait(lambda: task in view.panel.alarms.unacknowledged(), "the alarm in the book")
        wait(lambda: task in view.panel._ack_buttons, "its acknowledge button")
        view.panel.on_ack(task)
        assert view.panel.alarms.is_acknowledged(task)
        assert f"operator acknowledges alarm t{task}" in view.panel.log.markdown()
        wait(lambda: task not in view.panel._ack_buttons, "the button gone")
        wait(lambda: view.panel.summary_folder.visible, "the summary at the end")
        assert "completion rate (%)" in view.panel.summary.content
        view.panel.on_save()
        wait(lambda: view.saved, "the saved trace")
        assert view.saved[0].parent == tmp_path / "saved"
        assert str(view.saved[0]) in view.panel.summary_note.content
        view.panel.on_restart()
        wait(lambda: runner.restarts == 1 and not view.panel.summary_folder.visible, "a restart")
        assert any(text.startswith("run restarted") for _, text in view.panel.log.latest(200))
    finally:
        view.stop()


def test_with_a_token_the_consoles_buttons_are_behind_it_too(tmp_path):
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    sc = with_overrides(load_scenario("tiny"), **{"horizon.horizon_slots": 5})
    view = LiveViewer(LiveRunner(sc, "greedy", 1), "127.0.0.1", 0, token="t0ken-t0ken")
    try:
        # the acknowledge, save and restart buttons are GUI controls of this one server:
        # their clicks arrive only over its websocket, which the token guards
        with pytest.raises(InvalidStatus):
            connect(
                f"ws://127.0.0.1:{view.server.get_port()}/",
                subprotocols=[f"viser-v{viser.__version__}"],
            ).close()
    finally:
        view.stop()
