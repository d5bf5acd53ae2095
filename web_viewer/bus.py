"""The live view of a bus fleet: the master control's twin, as it publishes it over MQTT.

:class:`BusRunner` stands in for :class:`~web_viewer.live.LiveRunner` in the
:class:`~web_viewer.app.LiveViewer`: it subscribes to the master's twin topic
(``gastwin/v1/twin``, :meth:`desim.fleet.master.MasterCore.twin_view`) and turns each view
into a :class:`~web_viewer.frames.Frame` (robots where the twin believes them, with battery,
status and the rest of their order's path; the open tasks). "Raise alarm" publishes on the
alarm topic, as a station's alarm system would. The master owns the run: speed, pause and the
allocator are not the viewer's to change (those panel commands report that).
"""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from typing import Any

from desim.fleet.bus import BrokerAddress, make_client
from desim.fleet.common import ALARM_TOPIC, TWIN_TOPIC
from desim.scenario import Scenario
from desim.station import StationMap, build_station

from .frames import Frame, MetricsView, RobotFrame, TaskFrame, stack_slots
from .live import MetricsHistory

__all__ = ["BusPlantView", "BusRunner", "frame_of_view"]


def frame_of_view(view: dict[str, Any], station: StationMap, levels: int) -> Frame:
    """The frame of one twin view (pure: tested without a broker)."""
    t = float(view["t"])
    robots = tuple(
        RobotFrame(
            int(r["id"]),
            float(r["x"]),
            float(r["y"]),
            None if r.get("heading") is None else float(r["heading"]),
            str(r["status"]),
            float(r["battery_frac"]),
            r.get("task"),
            tuple((float(x), float(y)) for x, y in r.get("path", ())),
        )
        for r in view["robots"]
    )
    grid, points = station.grid, station.points
    tasks = []
    for task in view["tasks"]:
        if not 0 <= int(task["point"]) < len(points):
            continue
        x, y = grid.cell_center_xy(points[int(task["point"])].cell)
        deadline = task.get("deadline_t")
        tasks.append(
            TaskFrame(
                int(task["id"]),
                int(task["point"]),
                x,
                y,
                int(task["priority"]),
                bool(task["emergent"]),
                str(task["state"]),
                deadline is not None and t > float(deadline),
                task.get("robot"),
                arrival_t=float(task.get("arrival_t", t)),
                deadline_t=None if deadline is None else float(deadline),
            )
        )
    generated, completed = int(view["generated"]), int(view["completed"])
    queue = tuple(int(q) for q in view.get("queue", [0] * levels))
    metrics = MetricsView(
        t=t,
        # the bus view has no finished-task count: undefined until a task completes
        completion_pct=100.0 * completed / generated if completed else math.nan,
        mean_wait_min=math.nan,
        energy_wh=0.0,
        cost=0.0,
        queue=queue,
        backlog=len(tasks),
        deficit_wh=0.0,
        generated=generated,
        completed=completed,
        emergent_on_time_pct=math.nan,
    )
    finished = t >= float(view.get("horizon_s", float("inf")))
    return Frame(t, robots, stack_slots(tasks), (), metrics, finished)


@dataclass(frozen=True)
class BusPlantView:
    """The facts of a bus fleet's plant that the live viewer reads (those it reads of a
    :class:`desim.view.PlantView` when the plant runs here), as the master's twin views tell
    them: scenario, station, horizon, the clock (the last view's time) and the robots of
    the last view. Frozen: a new view replaces it."""

    scenario: Scenario
    station: StationMap
    horizon_s: float
    now: float = 0.0
    robots: tuple[RobotFrame, ...] = ()


class BusRunner:
    """Follow the master's twin on the broker at ``url`` (``mqtt://HOST:PORT``)."""

    def __init__(self, scenario: Scenario, url: str, *, station: StationMap | None = None):
        self.scenario = scenario
        station = station if station is not None else build_station(scenario)
        self.view = BusPlantView(scenario, station, scenario.horizon.horizon_s)
        self.seed = scenario.seed
        self.speed = 1.0
        self.policy_name = scenario.policy  # shown only: the master chooses
        self.ghost_threshold_m = 0.5
        self.paused = False
        self.failed = ""
        self.history = MetricsHistory(every_s=max(scenario.horizon.horizon_s / 500.0, 5.0))
        self.last_frame: Frame | None = None
        self.views = 0
        self._subscribers: list[Callable[[Frame], None]] = []
        self._lock = threading.Lock()
        self.addr = BrokerAddress.parse(url)
        self.client = make_client(self.addr, f"gastwin-viewer-{id(self):x}")
        self.client.on_connect = lambda c, *_: c.subscribe(TWIN_TOPIC, 0)
        self.client.on_message = self._on_message

    def _on_message(self, _client, _userdata, msg) -> None:
        try:
            view = json.loads(msg.payload)
            frame = frame_of_view(view, self.view.station, self.scenario.tasks.levels)
        except (ValueError, KeyError, TypeError, IndexError) as err:
            self.failed = f"bad twin view: {err}"
            return
        self.failed = ""
        self.view = dataclasses.replace(self.view, now=frame.t, robots=frame.robots)
        self.views += 1
        self._publish_frame(frame)

    def _publish_frame(self, frame: Frame) -> None:
        with self._lock:
            if frame.metrics is not None:
                self.history.add(frame.metrics)
            self.last_frame = frame
            for fn in list(self._subscribers):
                fn(frame)

    def publish(self) -> Frame:
        """Send the last frame (or an empty one) to every subscriber again; that frame."""
        frame = self.last_frame or Frame(0.0, (), ())
        self._publish_frame(frame)
        return frame

    def subscribe(self, fn: Callable[[Frame], None]) -> None:
        """Call ``fn(frame)`` for every frame from now on."""
        self._subscribers.append(fn)

    @staticmethod
    def _refuse(what: str) -> Future:
        future: Future = Future()
        future.set_exception(ValueError(f"{what} belongs to the master control"))
        return future

    def set_speed(self, _speed: float) -> Future:
        """Refused: the master owns the clock."""
        return self._refuse("the clock")

    def set_paused(self, _paused: bool) -> Future:
        """Refused: the master decides when the fleet runs."""
        return self._refuse("pausing")

    def set_policy(self, _name: str) -> Future:
        """Refused: the master chooses the allocator."""
        return self._refuse("the allocator")

    def set_ghost_threshold(self, metres: float) -> Future:
        """Set the ghost threshold (m) the panel shows; done at once."""
        self.ghost_threshold_m = float(metres)
        future: Future = Future()
        future.set_result(self.ghost_threshold_m)
        return future

    def raise_alarm(self, point: int) -> Future:
        """Publish an alarm at ``point`` on the alarm topic; the future gets the point."""
        future: Future = Future()
        if not 0 <= point < len(self.view.station.points):
            future.set_exception(ValueError(f"point {point}: no such inspection point"))
            return future
        payload = json.dumps({"point": int(point), "kind": "alarm"}).encode()
        info = self.client.publish(ALARM_TOPIC, payload, qos=1)
        future.set_result(point) if info.rc == 0 else future.set_exception(
            OSError(f"alarm not published (paho rc {info.rc})")
        )
        return future

    def start(self) -> None:
        """Connect to the broker and follow the twin topic (in paho's thread)."""
        self.client.connect_async(self.addr.host, self.addr.port, keepalive=5)
        self.client.loop_start()

    def stop(self, timeout: float = 5.0) -> None:
        """Disconnect from the broker and stop paho's thread."""
        self.client.disconnect()
        self.client.loop_stop()
