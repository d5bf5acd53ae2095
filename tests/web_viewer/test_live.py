"""The live runner: the plant stepped in slices leaves run_with_twin's trace; commands (alarm,
allocator, pause, speed) run between slices; scaled real time without any browser."""

from __future__ import annotations

import time

import pytest

from desim.errors import PolicyError
from desim.policy import make_policy
from desim.scenario import load_scenario, with_overrides
from desim.trace import Decided, Recorder
from desim.twin import run_with_twin
from web_viewer.frames import MetricsView
from web_viewer.live import LiveRunner, MetricsHistory


def _short(name: str, slots: int):
    return with_overrides(load_scenario(name), **{"horizon.horizon_slots": slots})


@pytest.mark.parametrize(
    ("name", "seed", "slots", "slice_s"), [("tiny", 3, 20, 7.3), ("gas_station", 1, 60, 41.0)]
)
def test_stepping_in_slices_leaves_the_same_trace_as_run_with_twin(name, seed, slots, slice_s):
    sc = _short(name, slots)
    plant_policy, twin_policy = make_policy("greedy", sc), make_policy("greedy", sc)
    plant_policy.reset(seed)
    twin_policy.reset(seed)
    reference, _ = run_with_twin(sc, plant_policy, twin_policy, seed, recorder=Recorder())
    runner = LiveRunner(sc, "greedy", seed, recorder=Recorder())
    t = 0.0
    while not runner.plant.finished:
        t += slice_s
        runner.step_to(t)
        runner.frame()  # drawing a frame reads the plant and brings the twin along
    assert runner.recorder.digest() == reference.recorder.digest()
    assert runner.recorder.count == reference.recorder.count


def test_an_alarm_is_raised_between_slices_and_shows_in_the_next_frame():
    runner = LiveRunner(_short("gas_station", 60), "greedy", 2)
    runner.step_to(300.0)
    future = runner.raise_alarm(12)
    assert not future.done()  # queued: nothing touches the plant until the thread drains
    assert runner.drain() == 1
    task_id = future.result(timeout=0)
    task = runner.plant.tasks[task_id]
    assert task.emergent and task.point == 12 and task.arrival_t == 300.0
    runner.step_to(301.0)
    frame = runner.frame()
    assert any(t.id == task_id and t.emergent for t in frame.tasks)
    bad = runner.raise_alarm(10_000)
    runner.drain()
    with pytest.raises(ValueError, match="no such inspection point"):
        bad.result(timeout=0)


def test_switching_the_allocator_takes_effect_at_the_next_decision():
    sc = _short("gas_station", 120)
    decided: list[Decided] = []
    runner = LiveRunner(sc, "greedy", 4)
    runner.recorder.listen(lambda ev: decided.append(ev) if isinstance(ev, Decided) else None)
    runner.step_to(1200.0)
    switched = runner.set_policy("random")
    runner.drain()
    assert switched.result(timeout=0) == "random" and runner.policy_name == "random"
    assert type(runner.policy).__name__ == "RandomPolicy"
    assert type(runner.twin.policy).__name__ == "RandomPolicy"
    before = len(decided)
    runner.step_to(7200.0)
    assert len(decided) > before
    unknown = runner.set_policy("no-such-allocator")
    runner.drain()
    with pytest.raises(PolicyError):
        unknown.result(timeout=0)
    assert runner.policy_name == "random"


def test_the_thread_runs_in_scaled_real_time_pauses_and_changes_speed_without_browsers():
    runner = LiveRunner(load_scenario("gas_station"), "greedy", 1, speed=200.0)
    frames = []
    runner.subscribe(frames.append)
    runner.start()
    try:
        time.sleep(1.0)
        t1 = runner.plant.now
        assert 100.0 < t1 < 320.0  # 200 sim s per wall s, give or take start-up
        assert 10 <= len(frames) <= 30  # about 20 frames a second
        runner.set_paused(True).result(timeout=5)
        paused_at = runner.plant.now
        time.sleep(0.4)
        assert runner.plant.now == paused_at
        assert len(frames) > 0 and frames[-1].t == paused_at
        runner.set_speed(1000.0).result(timeout=5)
        runner.set_paused(False).result(timeout=5)
        time.sleep(0.5)
        assert runner.plant.now - paused_at > 250.0
    finally:
        runner.stop()
    assert not runner.running
    with pytest.raises(ValueError):
        runner.set_speed(0.0)


def test_a_slow_plant_falls_behind_instead_of_stalling_the_frames():
    runner = LiveRunner(load_scenario("gas_station"), "greedy", 1, speed=1e9)
    runner.start()
    try:
        time.sleep(0.6)
    finally:
        runner.stop()
    assert runner.frames_published >= 5


def test_an_error_in_the_plant_thread_stops_the_plant_not_the_frames():
    runner = LiveRunner(load_scenario("gas_station"), "greedy", 1, speed=5000.0)

    def broken(decision):
        raise RuntimeError("allocator exploded")

    runner.policy.act = broken  # type: ignore[method-assign]
    runner.start()
    try:
        time.sleep(1.0)
        assert "allocator exploded" in runner.failed and runner.paused
        published = runner.frames_published
        time.sleep(0.3)
        assert runner.running and runner.frames_published > published
    finally:
        runner.stop()


def test_metrics_history_keeps_one_sample_per_interval_and_thins_itself():
    def view(t: float) -> MetricsView:
        return MetricsView(t, 100.0, 0.0, 0.0, 0.0, (0,), 0, 0.0, 0, 0, 100.0)

    history = MetricsHistory(every_s=10.0, max_len=8)
    kept = [history.add(view(t)) for t in (0.0, 5.0, 10.0, 12.0, 25.0)]
    assert kept == [True, False, True, False, True]
    for t in range(30, 200, 10):
        history.add(view(float(t)))
    assert len(history.samples) <= 8 and history.every_s > 10.0
    assert [m.t for m in history.samples] == sorted(m.t for m in history.samples)
