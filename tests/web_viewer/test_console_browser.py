"""The operator's console (issue 16) in a real headless Chromium, one screenshot per feature:
01 fleet table and robot labels, 02 legend, 03 alarm list (acknowledged) and the picked point
named on the map, 03b a point named by a click on the map, 04 event log, 05 twin link and
drift, 06 real speed and the falling-behind warning, 07 the run's summary (then save trace
and restart), 08 a late browser; in replay, 09 the slider in h:mm:ss and 10 the summary.

Each feature is checked on the page's text (the panel is HTML: fleet table rows, legend
entries, alarm rows, log lines, the clock's h:mm:ss, the summary table) or, for what viser
draws in WebGL (the robots' labels), on pixels where the labels are projected; and each gets
a PNG in the test's tmp dir, also copied to ``GASTWIN_SCREENSHOT_DIR`` when that is set. The
paths are printed (``pytest -rA`` or ``-s`` shows them). Waits are bounded and generous; no
assertion depends on how fast this machine is.

``GASTWIN_SCREENSHOT=docs/viewer.png python -m pytest tests/web_viewer/test_console_browser.py
-k live`` also writes the README's screenshot.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from desim.cli import main as desim_main
from desim.scenario import load_scenario, with_overrides
from tests.web_viewer.cdp import Chromium, Page, find_chromium
from tests.web_viewer.cdp import wait_for as _wait
from tests.web_viewer.test_browser import DISMISS_NOTICE, _canvas, _not_blank, _project
from web_viewer.app import LiveViewer, ReplayViewer
from web_viewer.cli import live_link, load_timeline
from web_viewer.console import parse_clock
from web_viewer.live import LiveRunner
from web_viewer.scene import BAR_Z

pytestmark = pytest.mark.slow

ROOT = Path(__file__).parents[2]
CLOCK = r"\d+:\d\d:\d\d"
TEXT = "document.body ? document.body.innerText : ''"
PANEL_READY = "document.body && document.body.innerText.includes('Fleet')"
CLICK = """((label) => {
  const found = [...document.querySelectorAll('button')].filter(
    (b) => b.innerText.trim().startsWith(label));
  if (!found.length) return false;
  found[found.length - 1].click();
  return true;
})(%s)"""
SCROLL_TO = """((label) => {
  const found = [...document.querySelectorAll('*')].filter((e) => [...e.childNodes].some(
    (n) => n.nodeType === 3 && n.textContent.trim() === label));
  if (!found.length) return false;
  found[0].scrollIntoView({block: 'start'});
  return true;
})(%s)"""
# the rows of the markdown table under a folder's title (cells joined by |)
TABLE_ROWS = """((label) => {
  const heads = [...document.querySelectorAll('*')].filter((e) => [...e.childNodes].some(
    (n) => n.nodeType === 3 && n.textContent.trim() === label));
  if (!heads.length) return [];
  let box = heads[0];
  while (box && !box.querySelector('table')) box = box.parentElement;
  if (!box) return [];
  return [...box.querySelector('table').querySelectorAll('tr')].map(
    (tr) => [...tr.querySelectorAll('th,td')].map((c) => c.innerText.trim()).join('|'));
})(%s)"""


# the rows of the first table whose header row starts with the given cells (joined by |)
TABLE_WITH_HEAD = """((head) => {
  for (const table of document.querySelectorAll('table')) {
    const rows = [...table.querySelectorAll('tr')].map(
      (tr) => [...tr.querySelectorAll('th,td')].map((c) => c.innerText.trim()).join('|'));
    if (rows.length && rows[0].startsWith(head)) return rows;
  }
  return [];
})(%s)"""
BUTTON_AT = """((label) => { const b = [...document.querySelectorAll('button')].find(
  (e) => e.innerText.trim() === label); if (!b) return null;
  const r = b.getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })(%s)"""
PAUSE_DISABLED = """(() => { const b = [...document.querySelectorAll('button')].find(
  (e) => /^(Pause|Resume)$/.test(e.innerText.trim())); return b ? b.disabled : null; })()"""
# where an element whose own text is ``label`` sits: [top, bottom, left, right] (px)
BOX_OF = """((label) => {
  const found = [...document.querySelectorAll('*')].filter((e) => [...e.childNodes].some(
    (n) => n.nodeType === 3 && n.textContent.trim() === label));
  if (!found.length) return null;
  const r = found[0].getBoundingClientRect();
  return [r.top, r.bottom, r.left, r.right];
})(%s)"""
CANVAS_BOX = """(() => { const c = [...document.querySelectorAll('canvas')].sort(
  (a, b) => b.width * b.height - a.width * a.height)[0];
  const r = c.getBoundingClientRect(); return [r.left, r.right, r.top, r.bottom]; })()"""
NUMBER_BOXES = """[...document.querySelectorAll('input.mantine-NumberInput-input')].filter(
  (e) => e.offsetParent !== null).length"""
TIME_BOX = r"""(() => { const e = [...document.querySelectorAll('input')].find(
  (i) => /^\d+:\d\d:\d\d$/.test(i.value)); return e ? e.value : null; })()"""


def _shot(page: Page, tmp_path: Path, name: str, scroll_to: str | None = None) -> Path:
    """A PNG of the page (the panel scrolled to ``scroll_to`` first), kept and printed."""
    if scroll_to is not None:
        assert page.evaluate(SCROLL_TO % json.dumps(scroll_to)), f"no '{scroll_to}' on the page"
        time.sleep(0.5)
    path = tmp_path / f"{name}.png"
    path.write_bytes(page.screenshot_png())
    out = os.environ.get("GASTWIN_SCREENSHOT_DIR")
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, Path(out) / path.name)
    print(f"screenshot {name}: {path}")
    return path


def _rows(page: Page, folder: str) -> list[list[str]]:
    return [row.split("|") for row in page.evaluate(TABLE_ROWS % json.dumps(folder))]


def _table(page: Page, head: str) -> list[list[str]]:
    return [row.split("|") for row in page.evaluate(TABLE_WITH_HEAD % json.dumps(head))]


def _text(page: Page) -> str:
    return page.evaluate(TEXT)


def _open(browser: Chromium, url: str, size: tuple[int, int] = (1400, 1000)) -> Page:
    page = browser.new_page("about:blank")
    page.set_viewport(*size)
    page.navigate(url)
    page.wait_for(PANEL_READY, timeout=90)
    page.wait_for(DISMISS_NOTICE, timeout=30)
    return page


@pytest.fixture
def chromium():
    exe = find_chromium()
    if exe is None:
        pytest.skip("chromium is not installed (.ci/run installs Debian's chromium)")
    browser = Chromium(exe, width=1400, height=1000)
    yield browser
    browser.close()


def _labels_show(viewer: LiveViewer, runner: LiveRunner, page: Page) -> list[int]:
    """Robots whose label pixels change when the label layer is switched off (plant paused)."""
    runner.set_paused(True).result(timeout=10)
    time.sleep(1.5)
    frame = runner.last_frame
    with_labels = page.screenshot()
    viewer.scene.set_layer("labels", False)
    time.sleep(1.5)
    without = page.screenshot()
    viewer.scene.set_layer("labels", True)
    camera = next(iter(viewer.server.get_clients().values())).camera
    scale = (1.0, 1.0)  # the 3D view at the page's top left, beside the docked panel
    limit = _canvas(with_labels).shape[1]
    shown = []
    for r in frame.robots:
        wx, wy, _ = viewer.layout.to_world(r.x, r.y)
        uv = _project(camera, (wx, wy, BAR_Z + 0.5))
        if uv is None:
            continue
        u, v = int(uv[0] * scale[0]), int(uv[1] * scale[1])
        if not (12 <= u < limit - 12 and 30 <= v < with_labels.shape[0] - 4):
            continue
        a = with_labels[v - 26 : v + 2, u - 12 : u + 13].astype(int)
        b = without[v - 26 : v + 2, u - 12 : u + 13].astype(int)
        if float(np.abs(a - b).mean()) > 6.0:
            shown.append(r.id)
    runner.set_paused(False).result(timeout=10)
    return shown


def _click_a_point(viewer: LiveViewer, page: Page) -> int:
    """Click (in the browser) on the inspection point nearest the middle of the view."""
    camera = next(iter(viewer.server.get_clients().values())).camera
    scale = 1.0  # the 3D view at the page's top left, beside the docked panel
    best = None
    for i, (wx, wy) in enumerate(viewer.layout.points):
        uv = _project(camera, (wx, wy, 0.05))
        if uv is None:
            continue
        off = math.hypot(uv[0] - camera.image_width * 0.4, uv[1] - camera.image_height * 0.5)
        if best is None or off < best[0]:
            best = (off, i, uv)
    assert best is not None, "no inspection point in view"
    _, point, (u, v) = best
    x, y = u * scale, v * scale
    page.call("Input.dispatchMouseEvent", type="mouseMoved", x=x, y=y)
    for kind in ("mousePressed", "mouseReleased"):
        page.call("Input.dispatchMouseEvent", type=kind, x=x, y=y, button="left", clickCount=1)
    return point


def test_live_console_fleet_legend_alarms_log_speed_twin_summary_and_late_join(tmp_path, chromium):
    scenario = with_overrides(
        load_scenario("gas_station"),
        **{"robots.count": 8, "tasks.routine_rate_per_min": 0.9, "horizon.horizon_slots": 1440},
    )
    scenario = live_link(scenario)  # the command line's default: a lossy twin link
    runner = LiveRunner(scenario, "greedy", 3, speed=20.0)
    viewer = LiveViewer(runner, "127.0.0.1", 0, save_dir=tmp_path / "saved")
    viewer.start()
    try:
        page = _open(chromium, viewer.url)
        _wait(lambda: viewer.clients >= 1, 30, "the browser to connect")
        _wait(lambda: _not_blank(page.screenshot()), 90, "the scene to render", poll=1.0)

        # fleet table: one row per robot with status, battery, task and ETA (h:mm:ss)
        def fleet() -> list[list[str]]:
            rows = _rows(page, "Fleet")
            busy = [r for r in rows[1:] if re.fullmatch(CLOCK, r[4]) and r[3].startswith("t")]
            return rows if len(rows) == 9 and busy else []

        rows = _wait(fleet, 60, "a fleet table of 8 robots with one on a task")
        assert rows[0] == ["robot", "status", "battery", "task", "ETA"]
        assert [r[0] for r in rows[1:]] == [f"r{i}" for i in range(8)]
        assert all(re.fullmatch(r"\d+ %", r[2]) for r in rows[1:])
        # robot labels: drawn in WebGL, so seen in pixels where each label is projected
        shown = _labels_show(viewer, runner, page)
        assert len(shown) >= 4, f"labels seen on screen for robots {shown} only"
        assert [lab.text for lab in viewer.scene._labels] == [f"r{i}" for i in range(8)]
        _shot(page, tmp_path, "01-fleet-and-labels", scroll_to="Fleet")

        # legend: the colours of robots, tasks and equipment (behind its tab)
        assert page.open_tab("Legend")
        _wait(lambda: "routine priority 1" in _text(page), 30, "the legend")
        text = _text(page)
        for entry in ("charging", "failed", "routine priority 1", "alarm (pulses)", "late",
                      "compressor", "valve", "dock", "twin ghost"):  # fmt: skip
            assert entry in text, f"legend lacks '{entry}'"
        _shot(page, tmp_path, "02-legend")

        # an alarm at p17 valve: named on the map, listed with point, age, deadline, robot;
        # acknowledged with its button, and the event log says so
        p17 = viewer.layout.point_labels.index(next(
            lab for lab in viewer.layout.point_labels if lab.startswith("p17 ")))  # fmt: skip
        viewer.panel.point.value = viewer.layout.point_labels[p17]
        _wait(lambda: viewer.scene._selection_name.visible, 10, "the point's name on the map")
        assert viewer.scene._selection_name.text == viewer.layout.point_labels[p17]
        assert page.open_tab("Operate")
        _wait(lambda: "Raise alarm" in _text(page), 30, "the Operate tab")
        assert page.evaluate(CLICK % json.dumps("Raise alarm")), "no 'Raise alarm' button"
        note = _wait(lambda: re.search(r"alarm task (\d+)", viewer.panel.alarm_note.content), 30,
                     "the alarm task")  # fmt: skip
        task = int(note.group(1))

        def alarm_row() -> list[str] | None:
            for row in _rows(page, "Alarms"):
                if row[0] == f"t{task}":
                    return row
            return None

        row = _wait(alarm_row, 30, "the alarm in the alarm list")
        assert row[1] == viewer.layout.point_labels[p17]
        assert re.fullmatch(CLOCK, row[2]) and re.match(CLOCK, row[3]), row
        assert row[5] == "no"
        _wait(lambda: (alarm_row() or ["", "", "", "", "–"])[4].startswith("r"), 60,
              "a robot assigned to the alarm")  # fmt: skip
        assert page.evaluate(CLICK % json.dumps(f"Acknowledge t{task}")), "no acknowledge button"
        _wait(lambda: (alarm_row() or [""] * 6)[5] == "✓", 30, "the alarm acknowledged")
        assert page.open_tab("Log")
        _wait(lambda: f"operator acknowledges alarm t{task}" in _text(page), 30, "the log line")
        log = _text(page)
        assert re.search(rf"{CLOCK} operator raises alarm t{task} at p17", log)
        assert re.search(rf"{CLOCK} r\d+ takes t\d+", log)
        _shot(page, tmp_path, "03-alarms-and-point-name", scroll_to="Alarms")

        # a click on the map names the inspection point there
        point = _click_a_point(viewer, page)
        _wait(lambda: viewer.scene._named.visible, 30, "the clicked point's name on the map")
        assert viewer.scene._named.text == viewer.layout.point_labels[point]
        _shot(page, tmp_path, "03b-point-named-by-click")
        _shot(page, tmp_path, "04-event-log")

        # twin: a lossy link by default, its drift shown; ghosts appear between syncs
        assert page.open_tab("Operate")
        _wait(lambda: "link: sync every 0:01:00, 20 % lost" in _text(page), 30, "the twin's link")
        _wait(lambda: runner.twin.report.syncs >= 2, 90, "two syncs")
        assert re.search(r"syncs: \d+ received, \d+ lost; last " + CLOCK + " ago", _text(page))
        _shot(page, tmp_path, "05-twin", scroll_to="Twin")

        # real speed beside the requested one; a warning when the plant falls behind
        _wait(lambda: re.search(r"20× asked, \d+× real", _text(page)), 30, "the real speed")
        runner.set_speed(1_000_000.0).result(timeout=10)
        _wait(lambda: "the plant falls behind" in _text(page), 60, "the falling-behind warning")
        assert re.search(r"1e\+06× asked, \d+× real", _text(page))
        _shot(page, tmp_path, "06-speed-behind", scroll_to="gastwin")

        # times in one format: the clock, the log, the alarm list
        text = _text(page)
        assert re.search(rf"t = {CLOCK} / 24:00:00", text)
        assert not re.search(r"t = \d+ s\b", text)

        # the run ends: its summary, "save trace" (a replayable file) and "restart"
        _wait(lambda: "Run finished" in _text(page) and "completion rate (%)" in _text(page),
              120, "the summary")  # fmt: skip
        summary = {r[0]: r[1] for r in _rows(page, "Run finished")[1:]}
        assert float(summary["completion rate (%)"]) > 0 and "twin: syncs received" in summary
        assert not [k for k in summary if "_" in k.replace("Q_1..Q_K", "")], summary  # labels
        # nothing to pause once the run has ended
        _wait(lambda: page.evaluate(PAUSE_DISABLED), 30, "the Pause button disabled")
        _shot(page, tmp_path, "07-summary", scroll_to="Run finished")
        assert page.evaluate(CLICK % json.dumps("Save trace"))
        _wait(lambda: viewer.saved, 30, "the saved trace")
        saved = viewer.saved[0]
        assert saved.parent == tmp_path / "saved" and saved.name.endswith(".jsonl")
        _wait(lambda: str(saved) in _text(page), 30, "the saved path in the panel")
        notes: list[str] = []
        timeline = load_timeline(str(saved), None, notes)
        assert timeline.end_t is not None
        assert page.evaluate(CLICK % json.dumps("Save trace"))  # never over the first one
        _wait(lambda: len(viewer.saved) == 2, 30, "the second saved trace")
        assert viewer.saved[1] != saved and saved.is_file()
        runner.set_speed(20.0).result(timeout=10)
        assert page.evaluate(CLICK % json.dumps("Restart"))
        _wait(lambda: runner.restarts == 1 and not runner.plant.finished, 30, "the restart")
        _wait(lambda: "Run finished" not in _text(page), 30, "the summary hidden again")
        _wait(lambda: re.search(r"t = 0:0\d:\d\d", _text(page)), 30, "the clock back near 0")

        # a browser that joins late gets the panel (fleet table and all) promptly
        runner.set_speed(600.0)
        time.sleep(3.0)
        started = time.monotonic()
        late = chromium.new_page(viewer.url)
        late.wait_for(PANEL_READY, timeout=90, poll=0.05)
        panel_s = time.monotonic() - started
        # the panel comes whole, with the current fleet table, not after the next update
        assert len(_rows(late, "Fleet")) == 9, _rows(late, "Fleet")
        print(f"late browser: panel after {panel_s:.1f} s")
        _wait(lambda: viewer.clients >= 2, 30, "two browsers")
        _shot(late, tmp_path, "08-late-join")
        target = os.environ.get("GASTWIN_SCREENSHOT")
        if target:
            runner.set_speed(20.0).result(timeout=10)
            for point in (3, 30, 44):
                runner.raise_alarm(point)
            time.sleep(8.0)
            runner.set_paused(True).result(timeout=10)
            time.sleep(1.5)
            shot = _shot(page, tmp_path, "readme", scroll_to="gastwin")
            # a small PNG for the repository: 256 colours
            Image.open(shot).convert("RGB").quantize(256).save(ROOT / target, optimize=True)
        assert runner.running and math.isfinite(runner.plant.now)
    finally:
        viewer.stop()


def test_replay_console_slider_in_clock_format_log_and_summary(tmp_path, capsys, chromium):
    trace = tmp_path / "run.jsonl"
    args = ["--scenario", "gas_station", "--seed", "2", "--horizon-slots", "60"]
    assert desim_main([*args, "--policy", "greedy", "--trace", str(trace)]) == 0
    capsys.readouterr()
    timeline = load_timeline(str(trace), None)
    viewer = ReplayViewer(timeline, "127.0.0.1", 0, speed=120.0)
    viewer.start()
    try:
        page = _open(chromium, viewer.url)
        text = _wait(lambda: "0:30:00" in _text(page) and _text(page), 60, "the slider's marks")
        for mark in ("0:00:00", "1:00:00"):
            assert mark in text, f"the slider lacks the mark {mark}"
        assert "time (h:mm:ss)" in text
        # the slider's box of seconds is hidden: the speed's is the one number box shown
        boxes = page.evaluate(NUMBER_BOXES)
        assert boxes == 1, f"{boxes} number boxes shown"
        _wait(lambda: re.fullmatch(CLOCK, page.evaluate(TIME_BOX) or ""), 30, "h:mm:ss in the box")
        assert page.open_tab("Log")
        _wait(lambda: re.search(rf"{CLOCK} r\d+ takes t\d+", _text(page)), 60, "the event log")
        _shot(page, tmp_path, "09-replay-slider", scroll_to="gastwin")
        viewer._seek(timeline.t_end)
        _wait(lambda: "Run finished" in _text(page), 60, "the replay's summary")
        assert any(r[0] == "completion rate (%)" for r in _rows(page, "Run finished"))
        _shot(page, tmp_path, "10-replay-summary", scroll_to="Run finished")
        viewer._seek(timeline.t_start)  # back from the end: no summary
        _wait(lambda: "Run finished" not in _text(page), 60, "the summary hidden")
    finally:
        viewer.stop()


def _within(page: Page, label: str, height: int) -> list[float]:
    box = page.evaluate(BOX_OF % json.dumps(label))
    assert box is not None, f"no '{label}' on the page"
    assert box[0] >= 0 and box[1] <= height, f"'{label}' is below the fold: {box}"
    return box


def _console_shot(page: Page, tmp_path: Path, name: str) -> None:
    """A screenshot for the README (``GASTWIN_CONSOLE_SHOTS=docs``: docs/console-NAME.png)."""
    shot = _shot(page, tmp_path, f"console-{name}")
    target = os.environ.get("GASTWIN_CONSOLE_SHOTS")
    if target:
        out = ROOT / target / f"console-{name}.png"
        Image.open(shot).convert("RGB").quantize(256).save(out, optimize=True)


def test_the_console_fits_1600_by_1000_with_tasks_alarms_and_an_honest_end(tmp_path, chromium):
    """Issue 26: at 1600 x 1000 the headline figures, the fleet, the open alarms and the open
    tasks are on screen at once and the yard is framed beside the panel, not under it; the
    task table sorts by age or priority and finished tasks go to the history with their
    outcome; closed alarms leave the open list with theirs; the completion plot is undefined
    before a task has finished; after the end Pause is disabled and the summary has labels."""
    width, height = 1600, 1000
    scenario = with_overrides(load_scenario("gas_station_heavy"), **{"horizon.horizon_slots": 60})
    runner = LiveRunner(live_link(scenario), "greedy", 1, speed=30.0)
    viewer = LiveViewer(runner, "127.0.0.1", 0, save_dir=tmp_path / "saved")
    page = _open(chromium, viewer.url, (width, height))
    viewer.start()
    try:
        _wait(lambda: viewer.clients >= 1, 30, "the browser to connect")
        _wait(lambda: len(_rows(page, "Fleet")) == 5, 60, "the fleet table")
        # the first screen: headline figures, fleet, open alarms, open tasks
        for label in ("completion", "Fleet", "Alarms", "Tasks"):
            _within(page, label, height)
        panel_left = _within(page, "Fleet", height)[2]
        left, right, top, bottom = page.evaluate(CANVAS_BOX)
        assert right <= panel_left + 1, f"the 3D view ({left}-{right}) runs under the panel"
        # the whole yard projects inside the view
        camera = next(iter(viewer.server.get_clients().values())).camera
        lay = viewer.layout
        for x, y in ((0, 0), (lay.width_m, 0), (0, lay.height_m), (lay.width_m, lay.height_m)):
            uv = _project(camera, (x, y, 0.0))
            assert uv is not None and 0 <= uv[0] <= camera.image_width, (x, y, uv)
            assert 0 <= uv[1] <= camera.image_height, (x, y, uv)
        # before any task has finished the completion rate is undefined, not 0 or 100 %
        assert (
            "n/a" in " ".join(_table(page, "completion|alarms on time")[1])
            or runner.fold.result().completed
        )
        _console_shot(page, tmp_path, "start")

        # alarms and a queue: open tasks with state and robot, sortable
        for point in (3, 30):
            runner.raise_alarm(point).result(timeout=10)
        tasks = _wait(lambda: (rows := _table(page, "task|point|kind|priority|age")) and len(rows) >= 5 and rows, 90,
                      "a task table of several tasks")  # fmt: skip
        assert tasks[0] == ["task", "point", "kind", "priority", "age", "state", "robot"]
        states = {r[5] for r in tasks[1:]}
        assert states <= {"waiting", "assigned", "in service", "preempted"}, states
        ages = [parse_clock(r[4]) for r in tasks[1:]]
        assert ages == sorted(ages, reverse=True), "not the oldest first"

        def sort_by_priority() -> bool:  # the tables above may move the button: click again
            button = page.evaluate(BUTTON_AT % json.dumps("priority"))
            if button is not None:
                page.click_at(*button)
                time.sleep(0.5)
            return viewer.panel.task_sort == "priority"

        _wait(sort_by_priority, 30, "the sort to change", poll=0.5)

        def by_priority() -> list[list[str]]:
            rows = _table(page, "task|point|kind|priority|age")[1:]
            rank = [(0 if r[3] == "alarm" else -int(r[3])) for r in rows]
            return rows if len(rows) >= 3 and rank == sorted(rank) else []

        _wait(by_priority, 60, "the tasks sorted by priority, alarms first")
        _wait(lambda: len(_rows(page, "Alarms")) >= 2, 30, "an open alarm")
        _wait(lambda: runner.plant.env.now > 1200.0, 120, "the run to go on")
        runner.set_paused(True).result(timeout=10)
        time.sleep(2.0)
        _console_shot(page, tmp_path, "mid")
        # finished tasks in the history, with their outcome
        assert page.open_tab("History")
        history = _wait(
            lambda: len(rows := _table(page, "task|point|kind|priority|arrived")) > 1 and rows,
            30,
            "history",
        )
        assert history[0] == ["task", "point", "kind", "priority", "arrived", "ended", "outcome"]
        assert all(re.fullmatch(r"completed|dropped|met \(.*to spare\)|late by .*", r[6])
                   for r in history[1:]), history  # fmt: skip
        runner.set_paused(False).result(timeout=10)
        assert page.open_tab("Tasks")

        # the end: Pause disabled, summary with labels; closed alarms with their outcome
        runner.set_speed(600.0).result(timeout=10)
        _wait(lambda: "Run finished" in _text(page), 180, "the summary")
        _wait(lambda: page.evaluate(PAUSE_DISABLED), 30, "the Pause button disabled")
        alarms = _rows(page, "Alarms")
        assert any(re.match(r"met|late by|dropped", cell) for row in alarms for cell in row), alarms
        assert "| t" not in viewer.panel.alarm_list.content.split("| closed |")[0] or (
            runner.last_frame is not None and any(t.emergent for t in runner.last_frame.tasks)
        )
        first = runner.history.samples[0]
        assert math.isnan(first.completion_pct)  # the completion plot starts undefined
        time.sleep(2.0)
        _console_shot(page, tmp_path, "end")
    finally:
        viewer.stop()
