"""The operator's console without a browser: time format, fleet rows and ETA, the legend, the
event log, the alarm book, the speed gauge and its warning, the summary, saving a trace, and
the live runner's restart and real speed (issue 16)."""

from __future__ import annotations

import dataclasses
import math
import re

import pytest

from desim.scenario import load_scenario, with_overrides
from desim.trace import (
    Assigned,
    Dropped,
    Fault,
    InspectEnd,
    LegStart,
    Preempted,
    RunEnd,
    Sync,
    TaskArrived,
    read_trace,
)
from web_viewer.cli import LIVE_SYNC_LOSS, LIVE_SYNC_S, live_link, load_timeline
from web_viewer.console import (
    AlarmBook,
    EventLog,
    SpeedGauge,
    TaskBook,
    alarms_markdown,
    event_line,
    fleet_markdown,
    fleet_rows,
    format_clock,
    headline_markdown,
    history_markdown,
    legend_entries,
    legend_html,
    outcome_text,
    parse_clock,
    replay_log_lines,
    save_trace,
    speed_line,
    summary_markdown,
    tasks_markdown,
    trace_file_name,
)
from web_viewer.frames import ROBOT_COLORS, Frame, RobotFrame, TaskFrame
from web_viewer.layout import BLOCK_STYLES
from web_viewer.live import LiveRunner

LABELS = ("p0 valve", "p1 meter", "p2 tank")


def _short(slots: int = 30):
    return with_overrides(load_scenario("gas_station"), **{"horizon.horizon_slots": slots})


# ---------------------------------------------------------------------- time
@pytest.mark.parametrize(
    ("t", "text"),
    [(0, "0:00:00"), (59.9, "0:00:59"), (61, "0:01:01"), (3600, "1:00:00"), (90061, "25:01:01")],
)
def test_times_read_h_mm_ss_and_parse_back(t, text):
    assert format_clock(t) == text
    assert parse_clock(text) == float(int(t))


def test_bad_clock_texts_are_refused():
    for bad in ("", "12", "1:2:3:4", "0:61:00", "0:00:75", "a:bc:de"):
        with pytest.raises(ValueError):
            parse_clock(bad)
    assert parse_clock("2:05") == 125.0  # m:ss
    assert format_clock(float("inf")) == "–" and format_clock(-61) == "-0:01:01"


# ---------------------------------------------------------------------- fleet
def test_fleet_rows_name_the_task_at_its_point_and_the_eta_in_clock_format():
    task = TaskFrame(12, 2, 0.0, 0.0, 1, False, "assigned", False, 0)
    frame = Frame(
        100.0,
        (
            RobotFrame(0, 1.0, 1.0, 0.0, "travelling", 0.834, 12, eta_t=4000.0),
            RobotFrame(1, 1.0, 1.0, None, "idle", 1.0, None, eta_t=100.0),
            RobotFrame(2, 1.0, 1.0, None, "to_dock", 0.1, None),
        ),
        (task,),
    )
    rows = fleet_rows(frame, LABELS)
    assert [(r.robot, r.status, r.battery, r.task, r.eta) for r in rows] == [
        ("r0", "travelling", "83 %", "t12 at p2 tank", "1:06:40"),
        ("r1", "idle", "100 %", "–", "now"),
        ("r2", "to dock", "10 %", "–", "–"),
    ]
    text = fleet_markdown(rows)
    assert text.splitlines()[0] == "| robot | status | battery | task | ETA |"
    assert "| r0 | travelling | 83 % | t12 at p2 tank | 1:06:40 |" in text


def test_a_live_frame_carries_each_robots_eta_from_the_plant():
    runner = LiveRunner(_short(), "greedy", 1)
    t, busy = 0.0, []
    while not busy and t < runner.plant.horizon_s:
        t += 60.0
        runner.step_to(t)
        frame = runner.frame()
        busy = [r for r in frame.robots if r.task is not None]
    assert busy, "no robot ever busy"
    for r in frame.robots:
        record = runner.plant.robots[r.id]
        assert r.eta_t == pytest.approx(runner.plant.robot_free_at(record).t)
        assert r.eta_t >= frame.t
    tasks = {t.id: t for t in frame.tasks}
    for r in busy:
        assert tasks[r.task].arrival_t <= frame.t


# ---------------------------------------------------------------------- legend
def test_the_legend_names_every_robot_status_task_kind_and_equipment():
    groups = legend_entries(levels=3)
    assert [text for _, text in groups["robots"]] == [s.replace("_", " ") for s in ROBOT_COLORS]
    assert {rgb for rgb, _ in groups["robots"]} == set(ROBOT_COLORS.values())
    tasks = [text for _, text in groups["tasks"]]
    assert tasks[:2] == ["routine priority 1", "routine priority 2"] and "late" in tasks
    station = {text for _, text in groups["station"]}
    assert {s.label.replace("_", " ") for s in BLOCK_STYLES.values()} <= station
    html = legend_html(3)
    assert html.count("background:rgb(") == sum(len(v) for v in groups.values())


# ---------------------------------------------------------------------- event log
def test_event_lines_tell_the_operator_what_happened():
    arrived = TaskArrived(5.0, 7, 1, "alarm", 3, 60.0, 605.0, True)
    assert event_line(arrived, LABELS) == "t7 alarm at p1 meter"
    routine = TaskArrived(5.0, 8, 2, "valve_check", 1, 60.0, None, False)
    assert event_line(routine, LABELS) == "t8 valve check at p2 tank"
    assert event_line(Assigned(6.0, 3, 7, 12.0), LABELS) == "r3 takes t7"
    fault = Fault(7.0, 2, "battery_empty", None, 3607.0)
    assert event_line(fault, LABELS) == "r2 fault (battery empty) until 1:00:07"
    assert event_line(Sync(8.0, 8.0, True, 0.0, 0.0), LABELS) == "twin sync lost"
    assert event_line(Sync(8.0, 8.0, False, 0.0, 0.0), LABELS) is None
    leg = LegStart(1.0, 0, 1, "task", 3.0, 1.0, 4.0, ((0.0, 0.0), (3.0, 0.0)))
    assert event_line(leg, LABELS) is None
    assert event_line(RunEnd(9.0), LABELS) == "run ended"


def test_the_event_log_is_a_ring_buffer_shown_newest_first():
    log = EventLog(size=3)
    assert log.markdown() == "*no events yet*"
    for k in range(5):
        log.add(60.0 * k, f"line {k}")
    assert len(log) == 3 and log.added == 5
    assert [text for _, text in log.latest(10)] == ["line 2", "line 3", "line 4"]
    assert log.markdown(2).splitlines() == ["`0:04:00` line 4  ", "`0:03:00` line 3"]
    log.feed(Assigned(300.0, 1, 2, 0.0), LABELS)
    assert log.latest(1) == [(300.0, "r1 takes t2")]


def test_a_replay_log_has_the_lines_of_its_trace_in_order(tmp_path, capsys):
    from desim.cli import main as desim_main

    trace = tmp_path / "run.jsonl"
    assert desim_main(["--scenario", "tiny", "--seed", "1", "--trace", str(trace)]) == 0
    capsys.readouterr()
    lines = replay_log_lines(read_trace(str(trace)), LABELS * 20)
    times = [t for t, _ in lines]
    assert lines and times == sorted(times) and lines[-1][1] == "run ended"
    assert any(re.fullmatch(r"r\d+ takes t\d+", text) for _, text in lines)


# ---------------------------------------------------------------------- alarms
def _alarm(tid, point=1, state="waiting", robot=None, arrival=100.0, deadline=700.0):
    return TaskFrame(tid, point, 0.0, 0.0, 3, True, state, False, robot, 0, arrival, deadline)


def test_the_alarm_book_lists_open_alarms_with_point_age_deadline_robot_and_ack():
    book = AlarmBook(keep_closed=1)
    routine = TaskFrame(1, 0, 0.0, 0.0, 1, False, "waiting", False, None)
    book.update(Frame(160.0, (), (routine, _alarm(4), _alarm(6, point=2, arrival=150.0))))
    rows = book.rows(160.0, LABELS)
    assert [(r.task, r.point, r.age, r.deadline, r.robot, r.acknowledged) for r in rows] == [
        (4, "p1 meter", "0:01:00", "0:11:40", "–", False),
        (6, "p2 tank", "0:00:10", "0:11:40", "–", False),
    ]
    assert book.unacknowledged() == [4, 6]
    assert book.acknowledge(6) and not book.acknowledge(6) and not book.acknowledge(99)
    assert book.unacknowledged() == [4]
    # alarm 4 is taken and runs late; alarm 6 is done (gone from the frame)
    closed = book.update(Frame(800.0, (), (_alarm(4, state="in_service", robot=3),)))
    assert closed == [6]
    rows = book.rows(800.0, LABELS)
    assert (rows[0].robot, rows[0].deadline) == ("r3", "0:11:40 (late 0:01:40)")
    assert [r.task for r in rows] == [4]  # a closed alarm leaves the open list
    (done,) = book.closed_rows(LABELS)
    assert (done.task, done.ended, done.outcome, done.acknowledged) == (
        6,
        "0:13:20",
        "closed",
        True,
    )
    assert not book.acknowledge(6)  # closed: nothing to acknowledge
    text = alarms_markdown(rows, book.closed_rows(LABELS))
    assert text.splitlines()[0] == "| alarm | point | age | deadline | robot | ack |"
    assert "| t4 | p1 meter | 0:11:40 | 0:11:40 (late 0:01:40) | r3 | **no** |" in text
    assert "| t6 | p2 tank | 0:13:20 | closed | – | ✓ |" in text
    assert "| t6 |" not in alarms_markdown(rows)
    # alarm 4 ends, served late: its outcome says by how much (from its records' end)
    ends = {4: (760.0, "completed")}
    book.update(Frame(900.0, (), ()), ends.get)
    assert book.rows(900.0, LABELS) == []
    closed = book.closed_rows(LABELS)
    assert [(r.task, r.outcome, r.robot) for r in closed] == [(4, "late by 0:01:00", "r3")]
    assert alarms_markdown([], closed).startswith("*no open alarms*")
    assert alarms_markdown([]) == "*no open alarms*"


def test_an_alarms_outcome_says_met_or_late_by_how_much_or_dropped():
    assert outcome_text("completed", 500.0, 700.0) == "met (0:03:20 to spare)"
    assert outcome_text("completed", 700.0, 700.0) == "met (0:00:00 to spare)"
    assert outcome_text("completed", 765.0, 700.0) == "late by 0:01:05"
    assert outcome_text("completed", 765.0, None) == "completed"
    assert outcome_text("dropped", 765.0, 700.0) == "dropped"


def _task(tid, point=0, priority=1, state="waiting", robot=None, arrival=0.0, emergent=False):
    deadline = arrival + 600.0 if emergent else None
    return TaskFrame(tid, point, 0.0, 0.0, priority, emergent, state, False, robot, 0, arrival,
                     deadline)  # fmt: skip


def test_the_task_book_lists_open_tasks_sortable_and_finished_ones_with_their_outcome():
    book = TaskBook()
    for ev in (
        TaskArrived(10.0, task=1, point=0, task_kind="gauge_reading", priority=1, service_s=60.0,
                    deadline_t=None, emergent=False),
        TaskArrived(20.0, task=2, point=1, task_kind="leak_sniffing", priority=2, service_s=60.0,
                    deadline_t=None, emergent=False),
        TaskArrived(30.0, task=3, point=2, task_kind="alarm", priority=3, service_s=60.0,
                    deadline_t=630.0, emergent=True),
    ):  # fmt: skip
        book.feed(ev)
    book.feed(Preempted(40.0, robot=0, task=1, by_task=3, remaining_s=20.0))
    frame = Frame(100.0, (), (
        _task(1, 0, 1, "waiting", None, 10.0),
        _task(2, 1, 2, "assigned", 1, 20.0),
        _task(3, 2, 3, "in_service", 0, 30.0, emergent=True),
    ))  # fmt: skip
    book.update(frame)
    rows = book.open_rows(100.0, LABELS)
    assert [(r.task, r.point, r.kind, r.priority, r.age, r.state, r.robot) for r in rows] == [
        (1, "p0 valve", "gauge reading", "1", "0:01:30", "preempted", "–"),
        (2, "p1 meter", "leak sniffing", "2", "0:01:20", "assigned", "r1"),
        (3, "p2 tank", "alarm", "alarm", "0:01:10", "in service", "r0"),
    ]
    assert [r.task for r in book.open_rows(100.0, LABELS, sort="priority")] == [3, 2, 1]
    text = tasks_markdown(rows)
    assert text.splitlines()[0] == "| task | point | kind | priority | age | state | robot |"
    assert "| t1 | p0 valve | gauge reading | 1 | 0:01:30 | preempted | – |" in text
    assert tasks_markdown(rows, limit=2).endswith("*1 more*")
    # the alarm completes within its deadline, task 2 is dropped; both leave the open list
    book.feed(InspectEnd(120.0, robot=0, task=3, energy_wh=1.0, completed=True))
    book.feed(Dropped(130.0, task=2))
    assert book.update(Frame(140.0, (), (_task(1, 0, 1, "assigned", 2, 10.0),))) == [2, 3]
    assert [r.state for r in book.open_rows(140.0, LABELS)] == ["assigned"]
    done = book.done_rows(LABELS)
    assert [(r.task, r.ended, r.outcome) for r in done] == [
        (3, "0:02:00", "met (0:08:30 to spare)"),
        (2, "0:02:10", "dropped"),
    ]
    assert "| t3 | p2 tank | alarm | alarm | 0:00:30 | 0:02:00 | met (0:08:30 to spare) |" in (
        history_markdown(done)
    )
    assert book.counts() == (1, 2)
    book.clear()
    assert book.counts() == (0, 0) and tasks_markdown([]) == "*no open tasks*"


def test_headline_figures_are_na_over_no_finished_task():
    from web_viewer.frames import metrics_view

    runner = LiveRunner(_short(10), "greedy", 1)
    runner.step_to(runner.plant.horizon_s)
    ran = runner.fold.result()  # a real run's metrics, its counts then set to each case
    fresh = dataclasses.replace(
        ran, completion_pct=100.0, mean_wait_min=0.0, generated=0, completed=0, dropped=0,
        never_started=0, emergent=0, emergent_on_time_pct=100.0,
    )  # fmt: skip
    view = metrics_view(fresh, 0.0, (0, 0, 0), 0, 0.0)
    assert math.isnan(view.completion_pct) and math.isnan(view.mean_wait_min)
    assert "**n/a** (0/0)" in headline_markdown(view)
    waiting = dataclasses.replace(fresh, generated=3, completion_pct=0.0, never_started=3)
    assert math.isnan(metrics_view(waiting, 60.0, (3, 0, 0), 3, 0.0).completion_pct)
    one = dataclasses.replace(waiting, completed=1, completion_pct=100.0 / 3, never_started=1)
    assert "**33.3 %** (1/3)" in headline_markdown(metrics_view(one, 90.0, (1, 0, 0), 2, 0.0))


# ---------------------------------------------------------------------- speed
def test_the_speed_gauge_measures_sim_seconds_per_wall_second_over_its_window():
    gauge = SpeedGauge(window_s=2.0)
    assert gauge.real() is None
    gauge.add(10.0, 0.0)
    gauge.add(10.2, 5.0)
    assert gauge.real() is None  # too short a window to tell
    for k in range(1, 11):
        gauge.add(10.0 + 0.5 * k, 12.5 * k)  # 25 sim s per wall s
    assert gauge.real() == pytest.approx(25.0)
    gauge.add(16.0, 100.0 + 60.0 * 1.0)  # faster now; the old samples leave the window
    assert gauge.real() > 25.0
    gauge.add(17.0, 3.0)  # time went back: a restart
    assert gauge.real() is None


def test_the_clock_warns_when_the_plant_falls_behind_the_requested_speed():
    assert speed_line(60.0, None, "running") == ("60× asked", False)
    text, behind = speed_line(60.0, 25.0, "running")
    assert behind and text.startswith("60× asked, 25× real") and "falls behind" in text
    assert "42 % of asked" in text
    assert speed_line(60.0, 59.0, "running") == ("60× asked, 59× real", False)
    assert speed_line(60.0, 0.0, "paused") == ("60× asked", False)
    assert speed_line(60.0, 0.0, "finished") == ("60× asked", False)


def test_the_live_runner_reports_its_real_speed_from_published_frames(monkeypatch):
    runner = LiveRunner(_short(), "greedy", 1, speed=60.0)
    ticks = [0.0]

    def fake_clock() -> float:  # one wall second per call
        ticks[0] += 1.0
        return ticks[0]

    monkeypatch.setattr("web_viewer.live.time.perf_counter", fake_clock)
    for k in range(5):
        runner.step_to(30.0 * k)  # 30 sim s per (fake) wall second
        runner.publish()
    assert runner.real_speed == pytest.approx(30.0)


# ---------------------------------------------------------------------- end of run
def test_the_summary_has_the_command_lines_metrics_and_the_twins_figures():
    runner = LiveRunner(_short(10), "greedy", 1)
    runner.step_to(runner.plant.horizon_s)
    assert runner.plant.finished
    metrics = runner.fold.result()
    text = summary_markdown(metrics, {"syncs": 3, "position_err_m_mean": 0.25})
    assert text.splitlines()[0] == "| metric | value |"
    assert f"| completion rate (%) | {metrics.completion_pct:.2f} |" in text
    assert "| tasks generated |" in text and "| mean Q_1..Q_K |" in text
    assert "| twin: syncs received | 3 |" in text
    assert "| twin: position error, mean (m) | 0.250 |" in text
    assert "syncs_lost" not in summary_markdown(metrics, {"syncs": 0, "syncs_lost": 0})
    assert "| twin: position error, mean (m) | n/a |" in summary_markdown(
        metrics, {"syncs": 0, "position_err_m_mean": 0.0}
    )
    empty = dataclasses.replace(metrics, generated=0, completed=0, completion_pct=100.0)
    assert "| completion rate (%) | n/a |" in summary_markdown(empty)


def test_a_saved_trace_is_whole_replayable_and_never_overwrites(tmp_path):
    runner = LiveRunner(_short(10), "greedy", 1)
    runner.step_to(runner.plant.horizon_s)
    events = runner.trace_events
    assert isinstance(events[-1], RunEnd) and events[-1].trace_digest
    name = trace_file_name("gas station/x", 1, "greedy")
    assert name == "gas-station-x-s1-greedy.jsonl"
    first = save_trace(events, tmp_path / "live", name)
    second = save_trace(events, tmp_path / "live", name)
    assert first == tmp_path / "live" / name and second.name == "gas-station-x-s1-greedy-2.jsonl"
    assert first.read_bytes() == second.read_bytes()
    assert sorted(p.name for p in (tmp_path / "live").iterdir()) == sorted(
        [first.name, second.name]
    )
    timeline = load_timeline(str(first), None)
    assert timeline.end_t == pytest.approx(runner.plant.horizon_s, abs=1e-3)


def test_a_restart_runs_the_same_seed_again_with_the_allocator_now_chosen():
    runner = LiveRunner(_short(30), "greedy", 4)
    seen: list = []
    restarted: list[int] = []
    runner.listen(seen.append)
    runner.on_restart(lambda: restarted.append(runner.restarts))
    runner.step_to(runner.plant.horizon_s)
    first = [type(e).__name__ for e in runner.trace_events]
    n_first = len(seen)
    future = runner.restart()
    runner.drain()
    assert future.result(timeout=0) == 1 and restarted == [1]
    assert runner.plant.now == 0.0 and not runner.plant.finished
    runner.step_to(runner.plant.horizon_s)
    assert [type(e).__name__ for e in runner.trace_events] == first  # same seed, same run
    # the listener carried over to the new recorder: it saw the whole second run
    assert [type(e).__name__ for e in seen[n_first:]] == first


# ---------------------------------------------------------------------- the twin's link
def test_the_live_view_links_its_twin_lossily_unless_told_otherwise():
    sc = load_scenario("gas_station")
    assert sc.twin.sync_s is None
    default = live_link(sc)
    assert (default.twin.sync_s, default.twin.sync_loss) == (LIVE_SYNC_S, LIVE_SYNC_LOSS)
    every_decision = live_link(sc, sync_s=0)
    assert (every_decision.twin.sync_s, every_decision.twin.sync_loss) == (None, 0.0)
    given = live_link(sc, sync_s=30, sync_loss=0.5, sync_latency_s=4)
    assert (given.twin.sync_s, given.twin.sync_loss, given.twin.sync_latency_s) == (30, 0.5, 4)
    own = with_overrides(sc, **{"twin.sync_s": 120.0, "twin.sync_loss": 0.1})
    assert (live_link(own).twin.sync_s, live_link(own).twin.sync_loss) == (120.0, 0.1)
