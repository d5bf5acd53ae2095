"""What :class:`agents.env.StationEnv` renders: a text frame and a top-down image of the yard.

Both are pure functions of the plant's public snapshot (:meth:`desim.sim.Simulation.snapshot`)
and the station, so rendering never changes a run.

- ``ansi``: the station in its own legend (``desim/station.py``), a header line (time, queue
  lengths Q_1..Q_K) and one line per robot (status, battery, task); on the map each robot is
  its id (0-9, then a-z), a point with a waiting alarm ``!``, with a waiting routine task ``*``.
- ``rgb_array``: an ``(H * scale, W * scale, 3)`` uint8 image, north up: free cells light,
  blocked ones dark (the no-go zone red-brown), roads grey, docks dark teal, inspection points
  green, points with a waiting task orange (an alarm: red), each robot a square of its own
  colour with its battery as the dark share of its bottom row.
"""

from __future__ import annotations

import numpy as np

from desim.snapshot import Snapshot
from desim.station import StationMap

__all__ = ["ROBOT_COLOURS", "ansi_frame", "robot_glyph", "rgb_frame"]

_GLYPHS = "0123456789abcdefghijklmnopqrstuvwxyz"
#: robot colours, repeated for larger fleets (tab10)
ROBOT_COLOURS = np.array(
    [
        (31, 119, 180),
        (255, 127, 14),
        (44, 160, 44),
        (214, 39, 40),
        (148, 103, 189),
        (140, 86, 75),
        (227, 119, 194),
        (127, 127, 127),
        (188, 189, 34),
        (23, 190, 207),
    ],
    dtype=np.uint8,
)
_FREE = (235, 235, 225)
_ROAD = (190, 190, 190)
_BLOCKED = (70, 70, 80)
_NOGO = (150, 70, 50)
_DOCK = (0, 70, 70)
_POINT = (60, 170, 80)
_WAITING = (250, 160, 30)
_ALARM = (230, 20, 20)


def robot_glyph(robot: int) -> str:
    """The character of robot ``robot`` on the text map (``+`` past 36 robots)."""
    return _GLYPHS[robot] if robot < len(_GLYPHS) else "+"


def _cell(station: StationMap, x: float, y: float) -> tuple[int, int]:
    """The (row, col) of a position in metres, clipped to the grid."""
    grid = station.grid
    row = min(max(int(y / grid.cell_m), 0), grid.height - 1)
    col = min(max(int(x / grid.cell_m), 0), grid.width - 1)
    return row, col


def _waiting_points(snap: Snapshot) -> dict[int, bool]:
    """Point index -> whether a waiting task there is an alarm (an alarm wins)."""
    out: dict[int, bool] = {}
    for task in snap.tasks:
        if task.state == "waiting":
            out[task.point] = out.get(task.point, False) or task.emergent
    return out


def ansi_frame(snap: Snapshot, station: StationMap, battery_wh: float) -> str:
    """The text frame (see the module docstring); ``battery_wh``: a robot's capacity."""
    rows = [list(line) for line in station.legend]
    for point, alarm in _waiting_points(snap).items():
        r, c = station.points[point].cell
        rows[r][c] = "!" if alarm else "*"
    lines = []
    for i, robot in enumerate(snap.robots):
        r, c = _cell(station, robot.x_now, robot.y_now)
        rows[r][c] = robot_glyph(i)
        task = robot.value("task")
        doing = f" task {task}" if task is not None else ""
        share = 100.0 * robot.battery_now_wh / battery_wh
        lines.append(f"{robot_glyph(i)}: {robot.status:<10} battery {share:5.1f} %{doing}")
    queues = " ".join(str(len(q)) for q in snap.waiting)
    header = f"t = {snap.t:.0f} s   Q_1..Q_K: {queues}   robots: {len(snap.robots)}"
    return "\n".join([header, *("".join(r) for r in rows), *lines]) + "\n"


def rgb_frame(snap: Snapshot, station: StationMap, battery_wh: float, scale: int = 6) -> np.ndarray:
    """The top-down image (see the module docstring), ``scale`` pixels per cell."""
    legend = np.array([list(line) for line in station.legend])
    image = np.empty((*legend.shape, 3), dtype=np.uint8)
    image[...] = _BLOCKED
    image[station.grid.passable] = _FREE
    image[legend == "="] = _ROAD
    image[legend == "x"] = _NOGO
    for dock in station.docks:
        image[dock] = _DOCK
    waiting = _waiting_points(snap)
    for point in station.points:
        alarm = waiting.get(point.id)
        image[point.cell] = _POINT if alarm is None else (_ALARM if alarm else _WAITING)
    image = np.repeat(np.repeat(image, scale, axis=0), scale, axis=1)
    for i, robot in enumerate(snap.robots):
        r, c = _cell(station, robot.x_now, robot.y_now)
        top, left = r * scale, c * scale
        image[top : top + scale, left : left + scale] = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        empty = scale - int(round(scale * min(max(robot.battery_now_wh / battery_wh, 0.0), 1.0)))
        if empty:  # the spent share of the battery, darkened on the bottom row
            image[top + scale - 1, left + scale - empty : left + scale] //= 3
    return image
