"""The set observation of the set-based learned allocator: every robot and every candidate task.

The slot observation of :mod:`agents.env` shows the deciding robot and its candidate tasks
only; the planners see the whole fleet. This one is a padded *set*: a global part, one row
per robot (up to ``max_robots``) and one row per candidate task (``tasks.candidates`` of them),
each row with a ``present`` flag, so one network serves any fleet size and queue length. It
is flattened into one float32 vector (Gymnasium's Box) in the order

    global (GLOBAL_FEATURES) | robots (max_robots x ROBOT_FEATURES) | tasks (slots x TASK_FEATURES)

and :class:`SetLayout` says where each part is. Every entry is clipped to [-10, 10].

Features (distances over the yard's diagonal, times over 10 min, energies over capacity):

- global: Q_k / 10 per level (3 levels; more are summed into the last), B / 50, D / (10 E-bar),
  free robots / M, time / horizon (0 in a ``time_free`` observer: the generalist's, which
  must not know how long the run has left), mean battery fraction, M / 10, preemptive flag;
- robot: present, is the decider, x, y now; x, y, time from now and battery when it will be
  free (from :func:`agents.assignment.robot_starts`, the planners' estimate); battery now;
  status idle / working (travelling, inspecting) / charging (to a dock, queued, charging) /
  failed;
- task: present, valid (the action mask, with the work-conserving rule), priority / K,
  emergent, age, service, x, y, the decider's path distance and travel time to it, its energy
  margin, the earliest time another robot could arrive there (free time + path / speed, 1 if
  none), the nearest other waiting task's path distance, deadline slack (1 if none).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.assignment import StationTables, station_tables
from desim.decision import Decision
from desim.records import Status

__all__ = [
    "GLOBAL_FEATURES",
    "ROBOT_FEATURES",
    "TASK_FEATURES",
    "SetLayout",
    "SetObserver",
]

GLOBAL_FEATURES = 10
ROBOT_FEATURES = 13
TASK_FEATURES = 15
#: robot rows of a set observation unless a run says otherwise: the most robots the set
#: network serves (the default of every ``max_robots``)
MAX_ROBOTS = 8

_LEVELS = 3
_TEN_MIN = 600.0


@dataclass(frozen=True)
class SetLayout:
    """Sizes of the parts of a flat set observation."""

    max_robots: int
    slots: int
    robot: int = ROBOT_FEATURES
    task: int = TASK_FEATURES
    glob: int = GLOBAL_FEATURES

    @property
    def size(self) -> int:
        """Length of the flat set observation."""
        return self.glob + self.max_robots * self.robot + self.slots * self.task

    def as_list(self) -> list[int]:
        """The sizes as a list (how a checkpoint records them)."""
        return [self.max_robots, self.slots, self.robot, self.task, self.glob]

    def split(self, obs):
        """(global (B, G), robots (B, R, Fr), tasks (B, N, Ft)) of a batch of flat vectors
        (numpy arrays or torch tensors)."""
        b = obs.shape[0]
        g_end = self.glob
        r_end = g_end + self.max_robots * self.robot
        return (
            obs[:, :g_end],
            obs[:, g_end:r_end].reshape(b, self.max_robots, self.robot),
            obs[:, r_end:].reshape(b, self.slots, self.task),
        )


def _status_onehot(st: Status) -> tuple[float, float, float, float]:
    if st is Status.IDLE:
        return (1.0, 0.0, 0.0, 0.0)
    if st in (Status.TRAVELLING, Status.INSPECTING):
        return (0.0, 1.0, 0.0, 0.0)
    if st in (Status.TO_DOCK, Status.QUEUED, Status.CHARGING):
        return (0.0, 0.0, 1.0, 0.0)
    return (0.0, 0.0, 0.0, 1.0)


class SetObserver:
    """Builds set observations for one layout (keeps the station's distance tables).

    ``time_free``: the time-remaining feature is 0, so a policy cannot learn habits tied to
    the end of its training episodes (the generalist checkpoint, :mod:`agents.generalist`)."""

    def __init__(self, layout: SetLayout, time_free: bool = False):
        self.layout = layout
        self.time_free = time_free
        self._tables: StationTables | None = None

    def __call__(self, decision: Decision, mask: np.ndarray) -> np.ndarray:
        """The flat observation of ``decision``; ``mask`` is the action mask the agent uses."""
        lay = self.layout
        sim = decision.sim
        if len(sim.robots) > lay.max_robots:
            raise ValueError(
                f"{len(sim.robots)} robots: the network was built for at most {lay.max_robots}"
            )
        if decision.n_slots != lay.slots:
            raise ValueError(f"{decision.n_slots} candidate slots: the network has {lay.slots}")
        self._tables = station_tables(sim.station, self._tables)
        out = np.zeros(lay.size, dtype=np.float32)
        g, robots, tasks = lay.split(out[None, :])
        batteries = self._global(decision, g[0])
        free_s, start_m, points = self._robots(decision, robots[0], batteries)
        self._tasks(decision, mask, tasks[0], free_s, start_m, points)
        np.clip(out, -10.0, 10.0, out=out)
        return out

    def _global(self, decision: Decision, g: np.ndarray) -> list[float]:
        """The global row: Q per level, backlog, deficit, idle share, time, mean battery,
        fleet size, whether the decision may preempt; each robot's battery now (Wh)."""
        sim, sc, m = decision.sim, decision.sim.scenario, len(decision.sim.robots)
        qs = sim.queue_state()
        q = list(qs.q[:_LEVELS]) + [0] * max(_LEVELS - len(qs.q), 0)
        if len(qs.q) > _LEVELS:
            q[-1] += sum(qs.q[_LEVELS:])
        budget = max(sc.energy.budget_wh_per_slot, 1e-6)
        batteries = [sim.battery_now(r) for r in sim.robots]
        g[:] = [
            *(x / 10.0 for x in q),
            qs.backlog / 50.0,
            qs.energy_deficit / (10.0 * budget),
            sum(1 for r in sim.robots if r.status is Status.IDLE) / m,
            0.0 if self.time_free else sim.now / sim.horizon_s,
            sum(batteries) / (sc.robots.battery_wh * m),
            m / 10.0,
            float(decision.preemptive),
        ]
        return batteries

    def _robots(
        self, decision: Decision, robots: np.ndarray, batteries: list[float]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A row per robot, with when and where each will be free (robot_starts' figures,
        computed here in one pass so that robot_free_at runs once a robot: yard512 has 100);
        each robot's seconds until free, metres from there to each candidate, the candidates'
        points."""
        sim, tables = decision.sim, self._tables
        assert tables is not None
        grid = sim.station.grid
        width, height = grid.width * grid.cell_m, grid.height * grid.cell_m
        cap = sim.scenario.robots.battery_wh
        m = len(sim.robots)
        points = np.array([c.point for c in decision.candidates], dtype=np.intp)
        free_s, free_wh, start_m = np.zeros(m), np.zeros(m), np.zeros((m, len(points)))
        cells = [sim.station.points[int(p)].cell for p in points]
        for r in sim.robots:
            i = r.id
            x, y = sim.position_now(r)
            fx, fy = x, y
            if r.status is Status.IDLE or (i == decision.robot and decision.preemptive):
                free_wh[i] = batteries[i]
                start_m[i] = [sim.distance_to(r, c) for c in cells]
            else:
                at = sim.robot_free_at(r)
                free_s[i], free_wh[i] = at.in_s, at.battery_wh
                if at.point is not None:
                    start_m[i] = tables.point_m[at.point, points]
                elif at.dock is not None:
                    start_m[i] = tables.dock_point_m[at.dock, points]
                else:
                    start_m[i] = [sim.distance_to(r, c) for c in cells]
                if at.point is not None or at.dock is not None:
                    fx, fy = grid.cell_center_xy(at.cell)
            robots[i, :] = [
                1.0,
                float(i == decision.robot),
                x / width,
                y / height,
                fx / width,
                fy / height,
                free_s[i] / _TEN_MIN,
                free_wh[i] / cap,
                batteries[i] / cap,
                *_status_onehot(r.status),
            ]
        return free_s, start_m, points

    def _tasks(
        self,
        decision: Decision,
        mask: np.ndarray,
        tasks: np.ndarray,
        free_s: np.ndarray,
        start_m: np.ndarray,
        points: np.ndarray,
    ) -> None:
        """A row per candidate task, with the soonest another robot could reach it and the
        nearest other candidate."""
        sim, tables = decision.sim, self._tables
        assert tables is not None
        sc, grid = sim.scenario, sim.station.grid
        width, height = grid.width * grid.cell_m, grid.height * grid.cell_m
        diag = math.hypot(width, height)
        cap, speed = sc.robots.battery_wh, sim.estimates.speed_mps
        cands = decision.candidates
        levels = sc.tasks.levels
        others = [r.id for r in sim.robots if r.id != decision.robot]
        if len(cands):
            arrive = free_s[others, None] + start_m[others] / speed if others else None
            best_other = arrive.min(axis=0) if arrive is not None else None
            between = tables.point_m[np.ix_(points, points)].copy()
            np.fill_diagonal(between, np.inf)
            nearest_task = between.min(axis=1) if len(cands) > 1 else np.full(1, np.inf)
        for j, c in enumerate(cands):
            px, py = grid.cell_center_xy(sim.station.points[c.point].cell)
            other_t = best_other[j] if best_other is not None else math.inf
            tasks[j, :] = [
                1.0,
                float(mask[j]),
                c.priority / levels,
                float(c.emergent),
                c.age_s / _TEN_MIN,
                c.service_s / _TEN_MIN,
                px / width,
                py / height,
                _finite(c.distance_m, diag, 1.0),
                _finite(c.travel_s, _TEN_MIN, 1.0),
                c.energy_margin_wh / cap,
                _finite(other_t, _TEN_MIN, 1.0),
                _finite(float(nearest_task[j]), diag, 1.0),
                _finite(c.deadline_slack_s, _TEN_MIN, 1.0),
                float(c.feasible),
            ]


def _finite(value: float, scale: float, default: float) -> float:
    return value / scale if math.isfinite(value) else default
