"""Line-of-sight smoothing of grid paths (the function form used by the plant and viewer)."""

from __future__ import annotations

from .clearance import ClearanceChecker
from .grid import OccupancyGrid
from .paths import Path


def smooth_path(grid: OccupancyGrid, path: Path, margin_m: float = 0.2) -> Path:
    """Shortcut ``path`` by straight segments that keep ``margin_m`` metres from blocked cells.

    Greedy string pulling over the path's waypoints: from the current anchor, advance while
    the straight segment to the next waypoint is clear (exact test, see
    :mod:`planning.clearance`), then make the last clear waypoint the new anchor. A segment of
    the input is always kept, so the result never crosses a blocked cell that the input did
    not, starts and ends at the same points and is never longer. Collinear points are dropped.
    ``cells`` is carried over as the route's cell sequence.
    """
    wp = path.waypoints.tolist()
    n = len(wp)
    if n <= 2:
        return path
    check = ClearanceChecker(grid, margin_m)
    kept = [wp[0]]
    anchor = 0
    while anchor < n - 1:
        j = anchor + 1
        while j + 1 < n and check.segment_ok(wp[anchor], wp[j + 1]):
            j += 1
        kept.append(wp[j])
        anchor = j
    return Path.from_waypoints(kept, path.cells).simplified()
