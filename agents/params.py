"""The parameters of the searching allocators as data: one frozen dataclass per allocator.

Each allocator's constructor takes these fields as keyword arguments, with these defaults
(the constructors read them from here, so there is one source). The registry
(:mod:`agents.registry`) names each allocator with its parameters' defaults, so
``python -m desim.scenario --list --json`` shows them and ``--policy-set KEY=VALUE`` changes
one, checked here, without importing the allocator (nor torch, nor OR-Tools). Searches take
iteration budgets, never wall-clock ones, so results repeat (docs/ARCHITECTURE.md habit 11).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "AntColonyParams",
    "AuctionParams",
    "GeneticParams",
    "LookaheadParams",
    "LyapunovParams",
    "MatchingParams",
    "OracleParams",
    "RoutingParams",
    "SpatialRuleParams",
    "SwarmParams",
    "TwinRolloutParams",
]

#: the battery fraction under which the work-conserving mask lets an idle robot charge
CHARGE_BELOW_FRAC = 0.8


def _at_least(name: str, value: float, low: float) -> None:
    if value < low:
        raise ValueError(f"{name}: {value} must be at least {low:g}")


def _fraction(name: str, value: float | None, *, optional: bool = False) -> None:
    if value is None and optional:
        return
    if value is None or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name}: {value} must be within [0, 1]")


@dataclass(frozen=True)
class RoutingParams:
    """Rolling-horizon VRP (``routing``): OR-Tools' guided local search, stopped after
    ``solution_limit`` solutions (and ``branch_limit`` branches of the first one)."""

    solution_limit: int = 60
    deadline_weight: float = 100.0  # Wh-equivalent per minute an alarm is predicted late
    task_factor: int = 3  # tasks planned: task_factor x tasks.candidates
    branch_limit: int = 5_000

    def __post_init__(self) -> None:
        _at_least("solution_limit", self.solution_limit, 1)
        _at_least("deadline_weight", self.deadline_weight, 0)
        _at_least("task_factor", self.task_factor, 1)
        _at_least("branch_limit", self.branch_limit, 1)


@dataclass(frozen=True)
class SwarmParams:
    """Random-key particle swarm over the fleet plan (``pso``)."""

    particles: int = 20
    iterations: int = 25
    inertia: float = 0.7
    c_personal: float = 1.5
    c_social: float = 1.5
    v_max: float = 0.3
    task_factor: int = 3

    def __post_init__(self) -> None:
        _at_least("particles", self.particles, 1)
        _at_least("iterations", self.iterations, 0)
        for name in ("inertia", "c_personal", "c_social"):
            _at_least(name, getattr(self, name), 0)
        _at_least("v_max", self.v_max, 0)
        _at_least("task_factor", self.task_factor, 1)


@dataclass(frozen=True)
class GeneticParams:
    """Genetic algorithm over the fleet plan (``ga``)."""

    population: int = 20
    generations: int = 25
    crossover: float = 0.9
    mutation: float = 0.3
    elite: int = 2
    task_factor: int = 3

    def __post_init__(self) -> None:
        _at_least("population", self.population, 2)
        _at_least("generations", self.generations, 0)
        _fraction("crossover", self.crossover)
        _fraction("mutation", self.mutation)
        _at_least("elite", self.elite, 0)
        if self.elite >= self.population:
            raise ValueError(f"elite: {self.elite} must be below population {self.population}")
        _at_least("task_factor", self.task_factor, 1)


@dataclass(frozen=True)
class AntColonyParams:
    """Ant colony over the fleet plan (``aco``)."""

    ants: int = 10
    iterations: int = 10
    alpha: float = 1.0
    beta: float = 2.0
    evaporation: float = 0.2
    tau_min: float = 0.05
    tau_max: float = 5.0
    task_factor: int = 3

    def __post_init__(self) -> None:
        _at_least("ants", self.ants, 1)
        _at_least("iterations", self.iterations, 0)
        _at_least("alpha", self.alpha, 0)
        _at_least("beta", self.beta, 0)
        _fraction("evaporation", self.evaporation)
        if not 0 < self.tau_min <= self.tau_max:
            raise ValueError(f"tau_min, tau_max: need 0 < {self.tau_min} <= {self.tau_max}")
        _at_least("task_factor", self.task_factor, 1)


@dataclass(frozen=True)
class AuctionParams:
    """Sequential single-item auction (``auction``)."""

    prefer_idle: bool = True
    insertion: str = "best"  # "best": cheapest position in the plan; "end": append only
    max_tasks: int | None = None  # tasks auctioned (None: tasks.candidates)

    def __post_init__(self) -> None:
        if self.insertion not in ("best", "end"):
            raise ValueError(f"insertion: '{self.insertion}' is not 'best' or 'end'")
        if self.max_tasks is not None:
            _at_least("max_tasks", self.max_tasks, 1)


@dataclass(frozen=True)
class MatchingParams:
    """Min-cost matching of free robots to tasks (``matching``)."""

    priority_offset_s: float = 1800.0  # seconds of cost taken off per priority level
    max_tasks: int | None = None  # tasks matched (None: 3 x tasks.candidates)

    def __post_init__(self) -> None:
        _at_least("priority_offset_s", self.priority_offset_s, 0)
        if self.max_tasks is not None:
            _at_least("max_tasks", self.max_tasks, 1)


@dataclass(frozen=True)
class LyapunovParams:
    """One-step drift-plus-penalty minimisation on forks (``ly``)."""

    lookahead_s: float = 300.0
    until_decision: bool = True
    base: str = "greedy"  # the allocator that runs the forks on
    count_running: bool = True
    common_interval: bool = True
    work_conserving: bool = True
    charge_below_frac: float | None = CHARGE_BELOW_FRAC

    def __post_init__(self) -> None:
        if self.lookahead_s <= 0:
            raise ValueError(f"lookahead_s: {self.lookahead_s} must be positive")
        _fraction("charge_below_frac", self.charge_below_frac, optional=True)


@dataclass(frozen=True)
class LookaheadParams:
    """Decision-time look-ahead over a base allocator (``lookahead``, ``dtppo-lookahead``):
    the base's top ``k`` actions (and the nearest task with ``nearest``) scored by
    ``horizon_s`` rollouts of ``rollout`` (the base when empty) in ``samples`` futures."""

    base: str = "greedy"
    rollout: str | None = None
    k: int = 2
    horizon_s: float = 600.0
    samples: int = 3
    nearest: bool = False
    work_conserving: bool = True
    charge_below_frac: float | None = CHARGE_BELOW_FRAC

    def __post_init__(self) -> None:
        _at_least("k", self.k, 1)
        _at_least("samples", self.samples, 0)
        if self.horizon_s <= 0:
            raise ValueError(f"horizon_s: {self.horizon_s} must be positive")
        _fraction("charge_below_frac", self.charge_below_frac, optional=True)


@dataclass(frozen=True)
class OracleParams:
    """The clairvoyant reference (``oracle``, not an online method): each base's top ``k``
    actions scored by a ``horizon_s`` rollout of the bases in forks of the true plant.
    ``bases``: allocator names, comma-separated; ``tau_s``: completions discounted by
    ``exp(-dt / tau_s)`` (None: counted as 1)."""

    bases: str = "nearest"
    k: int = 2
    horizon_s: float = 10800.0
    tau_s: float | None = None
    work_conserving: bool = True
    charge_below_frac: float | None = CHARGE_BELOW_FRAC

    def __post_init__(self) -> None:
        if not [b for b in self.bases.split(",") if b.strip()]:
            raise ValueError("bases: need at least one base allocator")
        _at_least("k", self.k, 1)
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s: {self.horizon_s} must be positive")
        if self.tau_s is not None and not self.tau_s > 0:
            raise ValueError(f"tau_s: {self.tau_s} must be positive (or None: no discount)")
        _fraction("charge_below_frac", self.charge_below_frac, optional=True)


@dataclass(frozen=True)
class TwinRolloutParams:
    """The online long-horizon look-ahead (``twin-rollout``, agents/teacher.py): the oracle's
    candidates and rollouts over ``futures`` futures sampled by the twin instead of the
    plant's true one. ``bases``: allocator names, comma-separated; ``z``: if above 0, another
    candidate than the first base's choice only when its mean gain in completions over the
    futures exceeds ``z`` standard errors of the paired difference; ``true_arrivals`` /
    ``true_noise``: clairvoyant ablations (the plant's own arrivals and faults / noise stream
    in the forks: not online; both with ``futures`` 1 is the oracle)."""

    bases: str = "nearest"
    k: int = 2
    horizon_s: float = 10800.0
    futures: int = 8
    z: float = 2.0
    true_arrivals: bool = False
    true_noise: bool = False
    work_conserving: bool = True
    charge_below_frac: float | None = CHARGE_BELOW_FRAC

    def __post_init__(self) -> None:
        if not [b for b in self.bases.split(",") if b.strip()]:
            raise ValueError("bases: need at least one base allocator")
        _at_least("k", self.k, 1)
        _at_least("futures", self.futures, 1)
        _at_least("z", self.z, 0.0)
        if not self.horizon_s > 0:
            raise ValueError(f"horizon_s: {self.horizon_s} must be positive")
        _fraction("charge_below_frac", self.charge_below_frac, optional=True)


@dataclass(frozen=True)
class SpatialRuleParams:
    """The spatial teacher rules (agents/rules.py, :class:`agents.rules.SpatialRule`): nearest
    (alarms first) with a one-step look-ahead in space and optional fleet coordination.

    ``beta``: a task's key is its distance + ``beta`` x the sum of the distances from it to
    its ``neighbours`` nearest other candidates. ``coord``: ``"off"``; ``"skip"`` (pass over
    a task another robot, idle or soon free, reaches more than ``slack_s`` sooner; all passed
    over: the plain key); ``"match"`` (the decider's task in a greedy matching of every robot
    to the candidates by estimated time of arrival, the others' times plus ``slack_s``).
    ``busy``: count robots that are not idle (their time to be free plus their travel from
    where they will be free); false: idle ones only. ``alarm_rank``: 0, alarms always first;
    r > 0, an alarm first only if fewer than r other robots reach it sooner. ``charge_frac``:
    charge beside routine work when the battery is below this fraction (0: never, nearest's
    rule). ``dock_free``: only while fewer robots are charging or on their way to a dock than
    the station has docks (an early charge that would queue at a dock is not taken)."""

    beta: float = 0.3
    neighbours: int = 1
    coord: str = "off"
    slack_s: float = 0.0
    busy: bool = True
    alarm_rank: int = 0
    charge_frac: float = 0.0
    dock_free: bool = False

    def __post_init__(self) -> None:
        _at_least("beta", self.beta, 0.0)
        _at_least("neighbours", self.neighbours, 1)
        if self.coord not in ("off", "skip", "match"):
            raise ValueError(f"coord: '{self.coord}' is not off, skip or match")
        _at_least("alarm_rank", self.alarm_rank, 0)
        _fraction("charge_frac", self.charge_frac)
