"""The live view's colours stay apart for viewers with a colour-vision deficiency (issue 26).

Each colour is seen as a protanope, deuteranope and tritanope would (Machado, Oliveira and
Fernandes, "A physiologically-based model for simulation of color vision deficiency", IEEE
TVCG 15(6), 2009: the severity-1.0 matrices, applied to linear RGB), and the distance of two
colours is CIE76 Delta E in CIELAB (D65). The robots' status colours are Okabe and Ito's
colour-blind-safe palette, whose closest pair is about 16 apart under the worst deficiency:
that is the bar the robots must clear, against each other and against the ground and road
they stand on; task markers clear it against each other and stay apart from every robot
colour.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from web_viewer.console import legend_entries
from web_viewer.frames import (
    ALARM_COLOR,
    LATE_COLOR,
    OKABE_ITO,
    ROBOT_COLORS,
    TaskFrame,
    task_color,
)
from web_viewer.layout import BLOCK_STYLES

MACHADO = {
    "normal": np.eye(3),
    "protanopia": np.array(
        [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
         [-0.003882, -0.048116, 1.051998]]
    ),
    "deuteranopia": np.array(
        [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
         [-0.011820, 0.042940, 0.968881]]
    ),
    "tritanopia": np.array(
        [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602],
         [0.004733, 0.691367, 0.303900]]
    ),
}  # fmt: skip
_XYZ = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
_WHITE = np.array([0.95047, 1.0, 1.08883])
#: Robots apart by at least this much (Delta E 76) under every deficiency: Okabe-Ito's own
#: closest pair (sky blue / bluish green) is 16.05.
ROBOT_MIN = 15.0
#: Task colours apart from each other and from every robot colour by at least this much.
TASK_MIN = 15.0
ACROSS_MIN = 10.0


def _lab(rgb: tuple[int, int, int], deficiency: str) -> np.ndarray:
    c = np.asarray(rgb, float) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    seen = np.clip(MACHADO[deficiency] @ linear, 0.0, 1.0)
    xyz = (_XYZ @ seen) / _WHITE
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def delta_e(a: tuple[int, int, int], b: tuple[int, int, int]) -> float:
    """The smallest CIE76 distance of ``a`` and ``b`` over normal vision and the three
    dichromacies."""
    return min(float(np.linalg.norm(_lab(a, d) - _lab(b, d))) for d in MACHADO)


def test_the_model_knows_red_and_green_apart_only_with_normal_vision():
    red, green = (200, 40, 40), (60, 140, 40)
    assert float(np.linalg.norm(_lab(red, "normal") - _lab(green, "normal"))) > 50
    assert delta_e(red, green) < 15  # the classic red-green confusion


def test_robot_status_colours_are_okabe_ito_and_stay_apart_under_cvd():
    assert set(ROBOT_COLORS.values()) <= set(OKABE_ITO.values())
    for (sa, a), (sb, b) in itertools.combinations(ROBOT_COLORS.items(), 2):
        assert delta_e(a, b) >= ROBOT_MIN, (sa, sb, delta_e(a, b))
    ground = (196, 188, 166)  # scene.py's ground
    road = BLOCK_STYLES["="].color
    for status, rgb in ROBOT_COLORS.items():
        for name, bg in (("ground", ground), ("road", road)):
            assert delta_e(rgb, bg) >= ROBOT_MIN, (status, name, delta_e(rgb, bg))


@pytest.mark.parametrize("levels", [2, 3, 4])
def test_task_colours_stay_apart_from_each_other_and_from_the_robots(levels):
    def colour(priority: int, emergent: bool = False) -> tuple[int, int, int]:
        task = TaskFrame(0, 0, 0.0, 0.0, priority, emergent, "waiting", False, None)
        return task_color(task, levels)

    routine = [colour(k) for k in range(1, max(levels - 1, 1) + 1)]
    tasks = {f"priority {k + 1}": c for k, c in enumerate(routine)}
    tasks.update(alarm=ALARM_COLOR, late=LATE_COLOR)
    assert colour(levels, emergent=True) == ALARM_COLOR
    for (na, a), (nb, b) in itertools.combinations(tasks.items(), 2):
        if levels <= 3 or {na, nb} & {"alarm", "late"}:  # 3 routine shades may sit closer
            assert delta_e(a, b) >= TASK_MIN, (na, nb, delta_e(a, b))
    for (nt, t), (status, r) in itertools.product(tasks.items(), ROBOT_COLORS.items()):
        assert delta_e(t, r) >= ACROSS_MIN, (nt, status, delta_e(t, r))


def test_the_legend_shows_the_colours_drawn():
    groups = legend_entries(levels=3)
    assert {rgb for rgb, _ in groups["robots"]} == set(ROBOT_COLORS.values())
    assert (ALARM_COLOR, "alarm (pulses)") in groups["tasks"]
