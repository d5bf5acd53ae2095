"""The live view in a real headless Chromium: the scene renders, robots move on screen, an
alarm raised from the panel reaches the plant, a second browser joining late sees the scene.

Chromium runs with software WebGL (SwiftShader) and is driven over the DevTools protocol
(:mod:`tests.web_viewer.cdp`). Robot pixels are checked where the robots are: each robot's
position is projected through the browser's own camera (viser reports it) and the pixels
there must change between two screenshots taken with the plant paused, while every layer
that moves besides the robots (tasks, paths, batteries, ghosts) is switched off.

The README's screenshot comes from the console's test
(:mod:`tests.web_viewer.test_console_browser`).
"""

from __future__ import annotations

import contextlib
import math
import time

import numpy as np
import pytest
from PIL import Image

from desim.scenario import load_scenario, with_overrides
from desim.trace import TaskArrived
from tests.web_viewer.cdp import Chromium, Page, find_chromium
from tests.web_viewer.cdp import wait_for as _wait
from web_viewer.app import LiveViewer
from web_viewer.live import LiveRunner
from web_viewer.panel import PANEL_WIDTH_PX
from web_viewer.scene import BODY_Z

GUI_READY = "document.body && document.body.innerText.includes('Fleet')"
DISMISS_NOTICE = """(() => {
  const found = [...document.querySelectorAll('div')].filter(
    (d) => d.innerText && d.innerText.startsWith('Software WebGL') && d.querySelector('button'));
  found.sort((a, b) => a.innerText.length - b.innerText.length);
  if (found.length) found[0].querySelector('button').click();
  return found.length;
})()"""
CLICK_RAISE = """(() => {
  const buttons = [...document.querySelectorAll('button')].filter(
    (b) => b.innerText.trim() === 'Raise alarm');
  if (!buttons.length) return false;
  buttons[buttons.length - 1].click();
  return true;
})()"""
MOVING_LAYERS = ("tasks", "paths", "batteries", "ghosts")

pytestmark = pytest.mark.slow


def _canvas(img: np.ndarray) -> np.ndarray:
    """The 3D canvas left of the control panel (docked at the right, PANEL_WIDTH_PX wide)."""
    return img[:, : img.shape[1] - PANEL_WIDTH_PX - 20]


def _not_blank(img: np.ndarray) -> bool:
    region = _canvas(img)
    colors = np.unique(region.reshape(-1, 3)[::7], axis=0)
    return len(colors) > 200 and float(region.std()) > 15.0


def _project(camera, world: tuple[float, float, float]) -> tuple[float, float] | None:
    """Pixel (u, v) of a world point through a viser client's camera (OpenCV axes)."""
    w, x, y, z = camera.wxyz
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    p = rot.T @ (np.asarray(world) - camera.position)
    if p[2] <= 0:
        return None
    focal = camera.image_height / 2 / math.tan(camera.fov / 2)
    return (
        camera.image_width / 2 + focal * p[0] / p[2],
        camera.image_height / 2 + focal * p[1] / p[2],
    )


def _length(path) -> float:
    return sum(math.dist(p, q) for p, q in zip(path, path[1:], strict=False))


def _paused_shot(runner: LiveRunner, page: Page) -> tuple[np.ndarray, dict[int, tuple]]:
    """Pause the plant, let the browser draw the last frame, screenshot; robot positions."""
    runner.set_paused(True).result(timeout=10)
    frame = runner.last_frame
    time.sleep(1.5)  # the paused frame reaches the browser and is rendered
    frame = runner.last_frame
    shot = page.screenshot()
    return shot, {r.id: (r.x, r.y) for r in frame.robots}


def _robots_moved_on_screen(viewer: LiveViewer, a, b, pos_a, pos_b) -> list[int]:
    """Robots that went at least 4 m and whose pixels changed both where they were (unless
    another robot stands there in b) and where they went (unless another stood there in a)."""
    camera = next(iter(viewer.server.get_clients().values())).camera
    # the 3D view sits at the page's top left (the panel is docked beside it), one screenshot
    # pixel a CSS pixel: a camera pixel is a screenshot pixel
    scale = (1.0, 1.0)
    limit = _canvas(a).shape[1]

    def changed_at(x: float, y: float) -> bool | None:
        uv = _project(camera, viewer.layout.to_world(x, y, BODY_Z))
        if uv is None:
            return None
        u, v = int(uv[0] * scale[0]), int(uv[1] * scale[1])
        if not (8 <= u < limit - 8 and 8 <= v < a.shape[0] - 8):
            return None
        pa = a[v - 6 : v + 7, u - 6 : u + 7].astype(int)
        pb = b[v - 6 : v + 7, u - 6 : u + 7].astype(int)
        return float(np.abs(pa - pb).mean()) > 12.0

    def crowded(x: float, y: float, positions: dict, me: int) -> bool:
        return any(math.hypot(px - x, py - y) < 3.0 for k, (px, py) in positions.items() if k != me)

    moved = []
    for rid, (xa, ya) in pos_a.items():
        xb, yb = pos_b[rid]
        if math.hypot(xb - xa, yb - ya) < 4.0:
            continue
        checks = []
        if not crowded(xa, ya, pos_b, rid):
            checks.append(changed_at(xa, ya))
        if not crowded(xb, yb, pos_a, rid):
            checks.append(changed_at(xb, yb))
        checks = [c for c in checks if c is not None]
        if checks and all(checks):
            moved.append(rid)
    return moved


def test_live_view_renders_moves_takes_alarms_and_serves_late_browsers(tmp_path):
    exe = find_chromium()
    if exe is None:
        pytest.skip("chromium is not installed (.ci/run installs Debian's chromium)")
    scenario = with_overrides(
        load_scenario("gas_station"),
        **{"robots.count": 8, "tasks.routine_rate_per_min": 0.9},
    )
    runner = LiveRunner(scenario, "greedy", 3, speed=12.0)
    alarms: list[TaskArrived] = []
    runner.recorder.listen(
        lambda ev: alarms.append(ev) if isinstance(ev, TaskArrived) and ev.emergent else None
    )
    viewer = LiveViewer(runner, "127.0.0.1", 0)
    viewer.start()
    browser = Chromium(exe)
    try:
        page = browser.new_page(viewer.url)
        page.wait_for(GUI_READY, timeout=60)
        page.wait_for(DISMISS_NOTICE, timeout=20)
        _wait(lambda: viewer.clients >= 1, 20, "the browser to connect")
        _wait(lambda: _not_blank(page.screenshot()), 60, "the scene to render", poll=1.0)

        # robots move on screen: an alarm far from the docks sends a robot on a long leg;
        # only robots are left moving, and the plant is paused for each shot
        far = max(
            range(len(viewer.layout.points)),
            key=lambda i: min(math.dist(viewer.layout.points[i], d) for d in viewer.layout.docks),
        )
        runner.raise_alarm(far).result(timeout=10)
        _wait(
            lambda: any(_length(r.path) > 20.0 for r in runner.last_frame.robots), 20, "a long leg"
        )
        for name in MOVING_LAYERS:
            viewer.scene.set_layer(name, False)
        a, pos_a = _paused_shot(runner, page)
        runner.set_paused(False)
        time.sleep(2.5)
        b, pos_b = _paused_shot(runner, page)
        assert _not_blank(a) and _not_blank(b), "the canvas is blank"
        moved = _robots_moved_on_screen(viewer, a, b, pos_a, pos_b)
        assert moved, (
            f"no robot's pixels changed where it was and where it went: {pos_a} -> {pos_b}"
        )
        for name in MOVING_LAYERS:
            viewer.scene.set_layer(name, True)
        runner.set_paused(False)

        # an alarm raised with the panel's button reaches the plant
        point = 17
        viewer.panel.point.value = viewer.layout.point_labels[point]
        before = len(alarms)
        assert page.open_tab("Operate"), "no 'Operate' tab"
        page.wait_for("document.body.innerText.includes('Raise alarm')", timeout=30)
        assert page.evaluate(CLICK_RAISE), "no 'Raise alarm' button on the page"
        _wait(lambda: any(ev.point == point for ev in alarms[before:]), 20, "the alarm task")
        task = next(ev for ev in alarms[before:] if ev.point == point)
        assert task.emergent and task.task_kind == "alarm"
        _wait(lambda: str(task.task) in viewer.panel.alarm_note.content, 10, "the panel's note")
        _wait(
            lambda: (
                any(t.id == task.task for t in runner.last_frame.tasks)
                or task.task not in runner.plant.tasks
            ),
            10,
            "the alarm's marker in a frame",
        )

        # a second browser joining late gets the whole scene; both stay connected
        time.sleep(2.0)
        late = browser.new_page(viewer.url)
        late.wait_for(GUI_READY, timeout=60)
        late.wait_for(DISMISS_NOTICE, timeout=20)
        _wait(lambda: viewer.clients >= 2, 20, "two browsers")
        _wait(lambda: _not_blank(late.screenshot()), 60, "the late browser's scene", poll=1.0)
        # the picture: a moment with robots under way, alarms out, the plant paused for it
        for far in (3, 30, 44):
            runner.raise_alarm(far)

        def under_way() -> bool:
            return sum(len(r.path) > 1 for r in runner.last_frame.robots) >= 2

        with contextlib.suppress(AssertionError):  # any moment will do for the picture
            _wait(under_way, 20, "robots under way", poll=0.05)
        runner.set_paused(True).result(timeout=10)
        time.sleep(1.5)
        png = page.screenshot_png()
        runner.set_paused(False)
        (tmp_path / "viewer.png").write_bytes(png)
        assert Image.open(tmp_path / "viewer.png").size[0] >= 1000
        assert runner.running and runner.plant.now > 0
    finally:
        browser.close()
        viewer.stop()
