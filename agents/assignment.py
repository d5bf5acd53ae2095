"""The fleet plan shared by the whole-fleet allocators: who serves which waiting task, in what
order, and what that costs (MODEL.md sections 5-7).

At a decision epoch :func:`build_problem` turns the :class:`~desim.decision.Decision` into a
:class:`FleetProblem`: the first ``max_tasks`` waiting tasks in candidate order and every robot
with the place and time it will be free (see :func:`robot_starts`), with distances from the
planning stack's cached fields (:class:`StationTables`, computed once per station).

**Encoding.** A plan is a permutation of the problem's tasks: a priority list. The shared
decoder (:meth:`FleetEvaluator.place`, vectorized over a batch of plans) walks the list and
gives each task to the robot that would *finish it earliest* after its previous work (list
scheduling), among the robots whose battery stays feasible (MODEL.md section 5: after the
task the robot must still reach its nearest dock above the reserve). The permutation thus
fixes both the assignment and every robot's visiting order; all permutations decode to a plan.

**Cost** (MODEL.md section 7, predicted over the plan)::

    C = alpha * sum(eta * travel_m + theta)  +  beta * phi * sum_k w_k * (finish - arrival) / 60

with ``w_k = lyapunov.priority_weights[k - 1]`` so that alarms go first; a task that no robot
can take within its battery costs ``INFEASIBLE_WH`` and is left out of the plan. Idle energy
and charging trips are not planned (a plan lasts until the next epoch, where it is re-made).

**The decider.** The robot of the decision may start its plan only with a task whose action is
valid (``decision.mask``): the decoder refuses it any other first task, so the plan's first
task of the decider is always an allowed action. :func:`plan_action` turns that task into the
action; if the decider gets no task, it waits (or charges when its battery is below
``robots.auto_charge_frac`` and charging is allowed), and with no valid task at all it does
what greedy does (charge if allowed, else wait). If the plan's task is somehow not a valid
candidate, the best valid candidate by greedy's rule (highest priority, then nearest) is
taken instead.

In a *preemptive* decision the decider is planned as free now at its current position (its
interrupted task is left out of the plan); it preempts only if the plan gives it an alarm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from desim.decision import Decision
from desim.policy import greedy_task
from desim.records import RobotRecord, Status
from desim.station import StationMap

__all__ = [
    "INFEASIBLE_WH",
    "FleetEvaluator",
    "FleetProblem",
    "PlanBatch",
    "StationTables",
    "build_problem",
    "greedy_valid",
    "idle_fallback",
    "plan_action",
    "robot_starts",
    "station_tables",
]

#: Cost (Wh-equivalent) of a task that no robot can take within its battery.
INFEASIBLE_WH = 1.0e5


@dataclass(frozen=True, eq=False)
class StationTables:
    """Exact path distances (m) between the station's points and docks, from its cache.

    ``point_m[i, j]``: point i to point j; ``dock_point_m[d, j]``: dock d to point j;
    ``point_dock_m[j]``: point j to its nearest dock.
    """

    station: StationMap
    point_m: np.ndarray
    dock_point_m: np.ndarray
    point_dock_m: np.ndarray


def station_tables(station: StationMap, cached: StationTables | None = None) -> StationTables:
    """The tables of ``station`` (``cached`` if it belongs to this very station)."""
    if cached is not None and cached.station is station:
        return cached
    cells = [p.cell for p in station.points]
    rows = np.array([c[0] for c in cells], dtype=np.intp)
    cols = np.array([c[1] for c in cells], dtype=np.intp)
    fields = station.distances
    # the field of goal j read at every start cell: distances are symmetric on the grid
    point_m = np.stack([fields.field(c)[rows, cols] for c in cells], axis=1)
    dock_point_m = np.stack([fields.field(d)[rows, cols] for d in station.docks], axis=0)
    tables = StationTables(station, point_m, dock_point_m, dock_point_m.min(axis=0))
    for arr in (point_m, dock_point_m, tables.point_dock_m):
        arr.flags.writeable = False
    return tables


@dataclass(frozen=True, eq=False)
class FleetProblem:
    """One epoch's planning problem. Times are seconds from now, distances m, energies Wh.

    Tasks (length n): ``task_ids``, ``points``, ``service_s``, ``inspect_wh``, ``weight``
    (priority weight), ``priority``, ``age_s`` (now - arrival), ``deadline_s`` (inf if none),
    ``slot`` (candidate action index, -1 beyond the candidates), ``valid_first`` (the decider may
    start with it). ``task_m`` (n, n) task to task, ``dock_m`` (n,) task to its nearest dock.
    Robots (length m): ``free_s``, ``battery_wh`` (at free time), ``idle`` (free now),
    ``start_m`` (m, n) from where the robot is free to each task; ``decider`` is a robot index.
    """

    task_ids: np.ndarray
    points: np.ndarray
    service_s: np.ndarray
    inspect_wh: np.ndarray
    weight: np.ndarray
    priority: np.ndarray
    age_s: np.ndarray
    deadline_s: np.ndarray
    slot: np.ndarray
    valid_first: np.ndarray
    task_m: np.ndarray
    dock_m: np.ndarray
    free_s: np.ndarray
    battery_wh: np.ndarray
    idle: np.ndarray
    start_m: np.ndarray
    decider: int
    speed_mps: float
    move_wh_per_m: float
    reserve_wh: float
    w_energy: float
    w_time_per_s: float

    @property
    def n_tasks(self) -> int:
        """Tasks in the problem."""
        return int(self.task_ids.size)

    @property
    def n_robots(self) -> int:
        """Robots in the problem."""
        return int(self.free_s.size)


def _position_row(decision: Decision, r: RobotRecord, cells: list) -> np.ndarray:
    sim = decision.sim
    return np.array([sim.distance_to(r, c) for c in cells], dtype=float)


def robot_starts(
    decision: Decision, tables: StationTables, points: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(free_s, battery_wh, idle, start_m) of every robot for tasks at ``points``.

    Where and when each robot is free is the plant's :meth:`~desim.sim.Simulation.robot_free_at`
    (the fleet manager's estimates); the decider of a preemptive decision counts as idle: here,
    now, its battery now. ``start_m`` is the distance from where it will be free to each point.
    """
    sim = decision.sim
    cells = [sim.station.points[int(p)].cell for p in points]
    m = len(sim.robots)
    free = np.zeros(m)
    battery = np.zeros(m)
    idle = np.zeros(m, dtype=bool)
    start = np.zeros((m, len(points)))
    for r in sim.robots:
        i = r.id
        if r.status is Status.IDLE or (i == decision.robot and decision.preemptive):
            idle[i] = True
            battery[i] = sim.battery_now(r)
            start[i] = _position_row(decision, r, cells)
            continue
        at = sim.robot_free_at(r)
        free[i], battery[i] = at.in_s, at.battery_wh
        if at.point is not None:
            start[i] = tables.point_m[at.point, points]
        elif at.dock is not None:
            start[i] = tables.dock_point_m[at.dock, points]
        else:
            start[i] = _position_row(decision, r, cells)
    return free, battery, idle, start


def build_problem(decision: Decision, tables: StationTables, max_tasks: int) -> FleetProblem:
    """The planning problem of ``decision`` over the first ``max_tasks`` waiting tasks."""
    sim = decision.sim
    sc = sim.scenario
    now = sim.now
    est = sim.estimates
    tasks = sim.queue.first(max(max_tasks, 0))
    n = len(tasks)
    slot = np.full(n, -1, dtype=np.intp)
    for i, c in enumerate(decision.candidates):
        if i < n and tasks[i].id == c.task:
            slot[i] = i
    valid_first = np.array([s >= 0 and bool(decision.mask[s]) for s in slot], dtype=bool)
    points = np.array([t.point for t in tasks], dtype=np.intp)
    weights = sc.lyapunov.priority_weights
    free, battery, idle, start = robot_starts(decision, tables, points)
    lyap = sc.lyapunov
    return FleetProblem(
        task_ids=np.array([t.id for t in tasks], dtype=np.intp),
        points=points,
        service_s=np.array([est.service_s(t) for t in tasks], dtype=float),
        inspect_wh=np.array([t.inspect_wh * t.remaining_s / t.service_s for t in tasks]),
        weight=np.array([weights[t.priority - 1] for t in tasks], dtype=float),
        priority=np.array([t.priority for t in tasks], dtype=np.intp),
        age_s=np.array([now - t.arrival_t for t in tasks], dtype=float),
        deadline_s=np.array(
            [t.deadline_t - now if t.deadline_t is not None else math.inf for t in tasks]
        ),
        slot=slot,
        valid_first=valid_first,
        task_m=tables.point_m[np.ix_(points, points)],
        dock_m=tables.point_dock_m[points],
        free_s=free,
        battery_wh=battery,
        idle=idle,
        start_m=start,
        decider=decision.robot,
        speed_mps=est.speed_mps,
        move_wh_per_m=est.move_wh_per_m,
        reserve_wh=sc.robots.reserve_frac * sc.robots.battery_wh,
        w_energy=lyap.w_energy,
        w_time_per_s=lyap.w_time * lyap.time_weight_wh_per_min / 60.0,
    )


@dataclass
class PlanBatch:
    """A batch of P partial plans being decoded: per plan and robot the time it is free
    (s from now), where it is (``loc``: a task index, or n + robot while at its start) and its
    battery; per plan the cost so far and the decider's first task (-1: none yet)."""

    t: np.ndarray
    loc: np.ndarray
    battery: np.ndarray
    cost: np.ndarray
    first: np.ndarray

    @property
    def size(self) -> int:
        """Plans in the batch."""
        return int(self.cost.size)


class FleetEvaluator:
    """Vectorized decoder and cost of :class:`FleetProblem` plans (see the module docstring)."""

    def __init__(self, problem: FleetProblem):
        p = self.p = problem
        n, m = p.n_tasks, p.n_robots
        # rows 0..n-1: from task i; rows n..n+m-1: from robot r's start (inf: unreachable)
        self._from = np.concatenate([p.task_m, p.start_m]).reshape(n + m, n)
        self._inv_speed = 1.0 / p.speed_mps
        # feasible iff battery - eta * travel >= reserve + theta + eta * (task -> nearest dock)
        self._need = p.reserve_wh + p.inspect_wh + p.move_wh_per_m * p.dock_m
        self._energy0 = p.inspect_wh
        self._time_w = p.w_time_per_s * p.weight
        self._age_cost = self._time_w * p.age_s

    def new_batch(self, size: int) -> PlanBatch:
        """``size`` empty plans: every robot free where and when the problem starts it."""
        p = self.p
        m = p.n_robots
        return PlanBatch(
            t=np.tile(p.free_s, (size, 1)),
            loc=np.tile(np.arange(p.n_tasks, p.n_tasks + m, dtype=np.intp), (size, 1)),
            battery=np.tile(p.battery_wh, (size, 1)),
            cost=np.zeros(size),
            first=np.full(size, -1, dtype=np.intp),
        )

    def options(self, batch: PlanBatch, tasks: np.ndarray):
        """For task ``tasks[k]`` of plan k and every robot: (finish s, travel m, feasible),
        arrays (P, m)."""
        p = self.p
        travel = self._from[batch.loc, tasks[:, None]]
        finish = batch.t + travel * self._inv_speed + p.service_s[tasks][:, None]
        with np.errstate(invalid="ignore"):  # inf * 0 Wh/m: unreachable stays infeasible
            ok = batch.battery - p.move_wh_per_m * travel >= self._need[tasks][:, None]
        d = p.decider
        ok[:, d] &= (batch.first >= 0) | p.valid_first[tasks]
        return finish, travel, ok

    def all_options(self, batch: PlanBatch) -> tuple[np.ndarray, np.ndarray]:
        """Earliest feasible finish (s; inf if none) and its robot, for every plan and task:
        arrays (P, n)."""
        n = self.p.n_tasks
        size = batch.size
        tasks = np.tile(np.arange(n), size)
        rep = PlanBatch(
            np.repeat(batch.t, n, axis=0),
            np.repeat(batch.loc, n, axis=0),
            np.repeat(batch.battery, n, axis=0),
            np.zeros(size * n),
            np.repeat(batch.first, n),
        )
        finish, _travel, ok = self.options(rep, tasks)
        finish = np.where(ok, finish, np.inf)
        robot = np.argmin(finish, axis=1)
        best = finish[np.arange(size * n), robot]
        return best.reshape(size, n), robot.reshape(size, n)

    def place(self, batch: PlanBatch, tasks: np.ndarray, robots: np.ndarray | None = None) -> None:
        """Append ``tasks[k]`` to plan k: on the earliest-finishing feasible robot, or on
        ``robots[k]`` if given (-1 or infeasible there: the task stays unplanned, penalized)."""
        p = self.p
        finish, travel, ok = self.options(batch, tasks)
        rows = np.arange(batch.size)
        if robots is None:
            robots = np.argmin(np.where(ok, finish, np.inf), axis=1)
            served = ok[rows, robots]
        else:
            robots = np.asarray(robots, dtype=np.intp)
            served = (robots >= 0) & ok[rows, np.maximum(robots, 0)]
            robots = np.maximum(robots, 0)
        f = finish[rows, robots]
        energy = p.move_wh_per_m * travel[rows, robots] + self._energy0[tasks]
        task_cost = p.w_energy * energy + self._time_w[tasks] * f + self._age_cost[tasks]
        batch.cost += np.where(served, task_cost, INFEASIBLE_WH)
        r_s, k_s = robots[served], rows[served]
        batch.t[k_s, r_s] = f[served]
        batch.battery[k_s, r_s] -= energy[served]
        batch.loc[k_s, r_s] = tasks[served]
        takes = served & (robots == p.decider) & (batch.first < 0)
        batch.first[takes] = tasks[takes]

    def evaluate(self, perms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Decode permutations ``perms`` (P, n): (cost (P,), decider's first task (P,))."""
        perms = np.atleast_2d(np.asarray(perms, dtype=np.intp))
        batch = self.new_batch(perms.shape[0])
        for j in range(perms.shape[1]):
            self.place(batch, perms[:, j])
        return batch.cost, batch.first

    def plan(self, perm: np.ndarray) -> list[list[int]]:
        """The routes (task indices per robot, in visiting order) of one permutation."""
        batch = self.new_batch(1)
        routes: list[list[int]] = [[] for _ in range(self.p.n_robots)]
        for task in np.asarray(perm, dtype=np.intp):
            before = batch.loc.copy()
            self.place(batch, np.array([task]))
            moved = np.flatnonzero(batch.loc[0] != before[0])
            if moved.size:
                routes[int(moved[0])].append(int(task))
        return routes


# ---------------------------------------------------------------------- answering
def greedy_valid(decision: Decision) -> int | None:
    """Greedy's pick among the valid task actions (:func:`desim.policy.greedy_task`)."""
    return greedy_task(decision)


def idle_fallback(decision: Decision) -> int:
    """What a robot does without a task of its own: with no valid task at all, charge if
    allowed, else wait (greedy's rule); otherwise wait, or charge if its battery is below
    ``robots.auto_charge_frac`` and charging is allowed."""
    charge = decision.charge_action
    if greedy_valid(decision) is None:
        return charge if decision.mask[charge] else decision.wait_action
    sim = decision.sim
    spec = sim.scenario.robots
    low = sim.battery_now(sim.robots[decision.robot]) < spec.auto_charge_frac * spec.battery_wh
    return charge if (low and decision.mask[charge]) else decision.wait_action


def plan_action(decision: Decision, problem: FleetProblem, first_task: int) -> int:
    """The action for the decider's first planned task (index into ``problem``; -1 = none)."""
    if first_task < 0:
        return idle_fallback(decision)
    slot = int(problem.slot[first_task])
    if slot >= 0 and decision.mask[slot]:
        return slot
    pick = greedy_valid(decision)
    return pick if pick is not None else idle_fallback(decision)
