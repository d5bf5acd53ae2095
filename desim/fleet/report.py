"""What the master reports: its twin's view for the live view, and the run's summary.

A mixin of :class:`desim.fleet.master.MasterCore`.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from desim.records import Status, TaskState

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore

__all__ = ["Reports"]


class Reports:
    """Mixin of :class:`~desim.fleet.master.MasterCore`: views and summary."""

    def twin_view(self: MasterCore) -> dict[str, Any]:
        """The master's twin now, as JSON-ready data (published on ``TWIN_TOPIC`` for the live
        view): each AGV where the twin believes it is, its battery, what it does and the rest
        of its order's path; the open tasks; the running counts."""
        cap = self.scenario.robots.battery_wh
        robots = []
        for a in self.agvs:
            if not a.seen:
                continue
            x, y = self.predict_xy(a, self.now)
            if a.fault or a.fatal:
                status = Status.FAILED.value
            elif a.charging:
                status = Status.CHARGING.value
            elif a.order_kind == "charge":
                status = Status.TO_DOCK.value
            elif a.order_kind == "task":
                task = self.tasks.get(a.task) if a.task is not None else None
                in_service = task is not None and task.state is TaskState.IN_SERVICE
                status = (Status.INSPECTING if in_service else Status.TRAVELLING).value
            else:
                status = Status.IDLE.value
            rest: list[list[float]] = []
            if a.path is not None and a.driving:
                s = min(
                    a.path_s + self.calibrator.speed_mps * max(self.now - a.t_state, 0.0),
                    a.path.length_m,
                )
                rest = [[float(x), float(y)]] + [
                    [float(px), float(py)]
                    for px, py, c in zip(
                        a.path.waypoints[:, 0],
                        a.path.waypoints[:, 1],
                        a.path.cumulative,
                        strict=True,
                    )
                    if c > s
                ]
            robots.append(
                {
                    "id": a.index,
                    "serial": a.serial,
                    "x": float(x),
                    "y": float(y),
                    "heading": float(a.theta) if a.driving else None,
                    "status": status,
                    "battery_frac": float(self.predict_battery(a, self.now) / cap),
                    "task": a.task,
                    "path": rest,
                }
            )
        tasks = [
            {
                "id": t.id,
                "point": t.point,
                "priority": t.priority,
                "emergent": t.emergent,
                "state": t.state.value,
                "robot": t.robot,
                "deadline_t": t.deadline_t,
            }
            for t in sorted(self.tasks.values(), key=lambda t: t.id)
        ]
        return {
            "t": self.now,
            "robots": robots,
            "tasks": tasks,
            "generated": self.counts["generated"],
            "completed": len(self.completed),
            "queue": list(self.queue.lengths()),
            "horizon_s": self.scenario.horizon.horizon_s,
        }

    def summary(self: MasterCore) -> dict[str, Any]:
        """Every task accounted for (completed + dropped + open = generated) and the counts."""
        open_by_state = Counter(t.state.value for t in self.tasks.values())
        generated = self.counts["generated"]
        pe = self.position_errors
        pm = self.position_errors_moving
        lat = self.dispatch_latency_s
        return {
            "t_s": round(self.now, 3),
            "generated": generated,
            "completed": len(self.completed),
            "dropped": len(self.dropped),
            "open": len(self.tasks),
            "open_by_state": dict(sorted(open_by_state.items())),
            "accounted": len(self.completed) + len(self.dropped) + len(self.tasks) == generated,
            "completion_pct": 100.0 * len(self.completed) / generated if generated else 0.0,
            "counts": dict(sorted((k, v) for k, v in self.counts.items() if k != "generated")),
            "rejected": dict(sorted(self.rejected.items())),
            "ignored": dict(sorted(self.ignored.items())),
            "position_err_m_p95": float(np.percentile(pe, 95)) if pe else 0.0,
            "position_err_m_mean": float(np.mean(pe)) if pe else 0.0,
            "position_err_m_p95_moving": float(np.percentile(pm, 95)) if pm else 0.0,
            "position_err_m_max": float(np.max(pe)) if pe else 0.0,
            "dispatch_latency_ms_p50": 1000 * float(np.percentile(lat, 50)) if lat else None,
            "dispatch_latency_ms_p95": 1000 * float(np.percentile(lat, 95)) if lat else None,
            "speed_estimate_mps": self.calibrator.speed_mps,
            "energy_estimate_wh_per_m": self.calibrator.move_wh_per_m,
            "agvs": {
                a.serial: {
                    "fault": a.fault,
                    "battery_wh": round(a.battery_wh, 3) if math.isfinite(a.battery_wh) else None,
                }
                for a in self.agvs
            },
        }
