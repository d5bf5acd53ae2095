"""Rolling-horizon metaheuristics: PSO, GA and ACO over the shared fleet plan (MODEL.md 11).

At every epoch each of them searches the permutations of the waiting tasks (the first
``task_factor`` x ``tasks.candidates`` in candidate order) for the fleet plan of least
predicted cost C, decoded and costed by :class:`agents.assignment.FleetEvaluator` (earliest
finishing feasible robot per task, battery-infeasible tasks penalized, alarms weighted by
``lyapunov.priority_weights``). The deciding robot takes its first task of the best plan
(:func:`agents.assignment.plan_action` says what happens when it has none).

Every search is seeded (its own :mod:`desim.rng` stream from ``reset(seed)``), runs a fixed
number of iterations (never a wall-clock budget) and starts from the candidate order (priority
desc, arrival asc), so it is never worse than that plan. Default budgets keep a decision under
50 ms on ``gas_station`` (``benchmarks/allocators.py`` measures them).
"""

from __future__ import annotations

import numpy as np

from agents.assignment import (
    FleetEvaluator,
    FleetProblem,
    StationTables,
    build_problem,
    plan_action,
    station_tables,
)
from agents.params import AntColonyParams, GeneticParams, SwarmParams
from desim.decision import Decision
from desim.rng import stream
from desim.scenario import Scenario

__all__ = ["AntColonyPolicy", "GeneticPolicy", "SwarmPolicy"]


class _FleetSearch:
    """Shared frame: build the problem, search, let the decider take its first task."""

    stream_name = ""  # each search's own stream of desim.rng

    def __init__(self, scenario: Scenario | None = None, *, task_factor: int = 3):
        self.task_factor = task_factor
        self._tables: StationTables | None = None
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int) -> None:
        self._rng = stream(seed, self.stream_name)

    def act(self, decision: Decision) -> int:
        sim = decision.sim
        self._tables = station_tables(sim.station, self._tables)
        problem = build_problem(decision, self._tables, self.task_factor * decision.n_slots)
        if problem.n_tasks == 0:
            return plan_action(decision, problem, -1)
        evaluator = FleetEvaluator(problem)
        if problem.n_tasks == 1:
            best = np.zeros(1, dtype=np.intp)
        else:
            best = self.search(problem, evaluator)
        _cost, first = evaluator.evaluate(best[None, :])
        return plan_action(decision, problem, int(first[0]))

    def search(self, problem: FleetProblem, evaluator: FleetEvaluator) -> np.ndarray:
        """The best permutation of ``problem``'s tasks found within the budget."""
        raise NotImplementedError


def _random_perms(rng: np.random.Generator, count: int, n: int) -> np.ndarray:
    """``count`` permutations of ``range(n)``, the first the identity (candidate order)."""
    perms = rng.permuted(np.tile(np.arange(n, dtype=np.intp), (count, 1)), axis=1)
    perms[0] = np.arange(n)
    return perms


class SwarmPolicy(_FleetSearch):
    """Random-key PSO: a particle is a key vector in [0, 1]^n, decoded to the permutation that
    sorts it (stable); velocities follow the standard inertia-weight update towards the
    particle's and the swarm's best keys, clipped to +-``v_max``, keys clipped to [0, 1].
    Particle 0 starts on the candidate order.

    Parameters (defaults): ``particles`` 20, ``iterations`` 25, ``inertia`` 0.7,
    ``c_personal`` 1.5, ``c_social`` 1.5, ``v_max`` 0.3, ``task_factor`` 3.
    """

    stream_name = "pso"

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        particles: int = SwarmParams.particles,
        iterations: int = SwarmParams.iterations,
        inertia: float = SwarmParams.inertia,
        c_personal: float = SwarmParams.c_personal,
        c_social: float = SwarmParams.c_social,
        v_max: float = SwarmParams.v_max,
        task_factor: int = SwarmParams.task_factor,
    ):
        super().__init__(scenario, task_factor=task_factor)
        self.particles, self.iterations = particles, iterations
        self.inertia, self.c_personal, self.c_social, self.v_max = (
            inertia,
            c_personal,
            c_social,
            v_max,
        )

    def search(self, problem: FleetProblem, evaluator: FleetEvaluator) -> np.ndarray:
        """The task order particle swarm optimisation finds for ``problem``."""
        rng, n, s = self._rng, problem.n_tasks, self.particles
        x = rng.random((s, n))
        x[0] = np.linspace(0.0, 1.0, n)
        v = rng.uniform(-self.v_max, self.v_max, (s, n))
        cost, _ = evaluator.evaluate(np.argsort(x, axis=1, kind="stable"))
        p_x, p_cost = x.copy(), cost.copy()
        g = int(np.argmin(p_cost))
        for _ in range(self.iterations):
            r1, r2 = rng.random((s, n)), rng.random((s, n))
            v = (
                self.inertia * v
                + self.c_personal * r1 * (p_x - x)
                + self.c_social * r2 * (p_x[g] - x)
            )
            np.clip(v, -self.v_max, self.v_max, out=v)
            x = np.clip(x + v, 0.0, 1.0)
            cost, _ = evaluator.evaluate(np.argsort(x, axis=1, kind="stable"))
            better = cost < p_cost
            p_x[better], p_cost[better] = x[better], cost[better]
            g = int(np.argmin(p_cost))
        return np.argsort(p_x[g], kind="stable")


def order_crossover(p1: np.ndarray, p2: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """OX, vectorized over rows: the child keeps a random segment of ``p1`` in place and fills
    the other positions, left to right, with the remaining genes in ``p2``'s order."""
    size, n = p1.shape
    a = rng.integers(0, n, size)
    b = rng.integers(0, n, size)
    lo, hi = np.minimum(a, b), np.maximum(a, b) + 1
    pos = np.arange(n)
    seg = (pos >= lo[:, None]) & (pos < hi[:, None])  # (size, n) positions kept from p1
    taken = np.zeros((size, n), dtype=bool)
    rows = np.repeat(np.arange(size), n)
    taken[rows, p1.ravel()] = seg.ravel()
    keep = ~taken[np.arange(size)[:, None], p2]  # genes of p2 not in p1's segment
    genes = np.take_along_axis(p2, np.argsort(~keep, axis=1, kind="stable"), axis=1)
    slots = np.argsort(seg, axis=1, kind="stable")  # free positions first, ascending
    free_count = (~seg).sum(axis=1)
    from_p1 = np.take_along_axis(p1, slots, axis=1)
    fill = np.where(pos[None, :] < free_count[:, None], genes, from_p1)
    child = np.empty_like(p1)
    np.put_along_axis(child, slots, fill, axis=1)
    return child


def swap_mutation(perms: np.ndarray, rate: float, rng: np.random.Generator) -> np.ndarray:
    """Each row, with probability ``rate``, swaps two random positions."""
    size, n = perms.shape
    out = perms.copy()
    rows = np.flatnonzero(rng.random(size) < rate)
    i = rng.integers(0, n, rows.size)
    j = rng.integers(0, n, rows.size)
    out[rows, i], out[rows, j] = perms[rows, j], perms[rows, i]
    return out


class GeneticPolicy(_FleetSearch):
    """GA on permutations: binary tournament selection, order crossover (OX) with probability
    ``crossover``, swap mutation with probability ``mutation`` per child, the ``elite`` best
    carried over unchanged. Individual 0 starts as the candidate order, the rest at random.

    Parameters (defaults): ``population`` 20, ``generations`` 25, ``crossover`` 0.9,
    ``mutation`` 0.3, ``elite`` 2, ``task_factor`` 3.
    """

    stream_name = "ga"

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        population: int = GeneticParams.population,
        generations: int = GeneticParams.generations,
        crossover: float = GeneticParams.crossover,
        mutation: float = GeneticParams.mutation,
        elite: int = GeneticParams.elite,
        task_factor: int = GeneticParams.task_factor,
    ):
        super().__init__(scenario, task_factor=task_factor)
        self.population, self.generations = population, generations
        self.crossover, self.mutation, self.elite = crossover, mutation, elite

    def _tournament(self, cost: np.ndarray, count: int) -> np.ndarray:
        a = self._rng.integers(0, cost.size, count)
        b = self._rng.integers(0, cost.size, count)
        return np.where(cost[a] <= cost[b], a, b)

    def search(self, problem: FleetProblem, evaluator: FleetEvaluator) -> np.ndarray:
        """The task order the genetic algorithm finds for ``problem``."""
        rng, n, size = self._rng, problem.n_tasks, self.population
        pop = _random_perms(rng, size, n)
        cost, _ = evaluator.evaluate(pop)
        kids = size - self.elite
        for _ in range(self.generations):
            order = np.argsort(cost, kind="stable")
            p1 = pop[self._tournament(cost, kids)]
            p2 = pop[self._tournament(cost, kids)]
            cross = rng.random(kids) < self.crossover
            children = p1.copy()
            if cross.any():
                children[cross] = order_crossover(p1[cross], p2[cross], rng)
            children = swap_mutation(children, self.mutation, rng)
            child_cost, _ = evaluator.evaluate(children)
            keep = order[: self.elite]
            pop = np.concatenate([pop[keep], children])
            cost = np.concatenate([cost[keep], child_cost])
        return pop[int(np.argmin(cost))]


class AntColonyPolicy(_FleetSearch):
    """Ant colony: each ant builds a permutation position by position while the plan decodes,
    choosing the next task with probability ~ tau[pos, task]^alpha * eta^beta, where the
    heuristic eta = w_k / (60 + earliest feasible finish s) favours urgent, quick tasks. After
    each iteration pheromone evaporates (tau *= 1 - rho) and the iteration-best and best-so-far
    ants deposit best_cost / their_cost on their (position, task) pairs; tau stays in
    [``tau_min``, ``tau_max``] (max-min ant system). The best-so-far starts as the candidate
    order.

    Parameters (defaults): ``ants`` 10, ``iterations`` 10, ``alpha`` 1.0, ``beta`` 2.0,
    ``evaporation`` 0.2, ``tau_min`` 0.05, ``tau_max`` 5.0, ``task_factor`` 3.
    """

    stream_name = "aco"

    def __init__(
        self,
        scenario: Scenario | None = None,
        *,
        ants: int = AntColonyParams.ants,
        iterations: int = AntColonyParams.iterations,
        alpha: float = AntColonyParams.alpha,
        beta: float = AntColonyParams.beta,
        evaporation: float = AntColonyParams.evaporation,
        tau_min: float = AntColonyParams.tau_min,
        tau_max: float = AntColonyParams.tau_max,
        task_factor: int = AntColonyParams.task_factor,
    ):
        super().__init__(scenario, task_factor=task_factor)
        self.ants, self.iterations = ants, iterations
        self.alpha, self.beta, self.evaporation = alpha, beta, evaporation
        self.tau_min, self.tau_max = tau_min, tau_max

    def _construct(self, problem: FleetProblem, evaluator: FleetEvaluator, tau: np.ndarray):
        rng, n, a = self._rng, problem.n_tasks, self.ants
        batch = evaluator.new_batch(a)
        open_ = np.ones((a, n), dtype=bool)
        perms = np.empty((a, n), dtype=np.intp)
        rows = np.arange(a)
        for j in range(n):
            finish, _robot = evaluator.all_options(batch)
            eta = np.where(np.isfinite(finish), problem.weight / (60.0 + finish), 1e-6)
            score = np.where(open_, tau[j] ** self.alpha * eta**self.beta, 0.0)
            cum = np.cumsum(score, axis=1)
            u = rng.random(a) * cum[:, -1]
            pick = np.minimum((cum < u[:, None]).sum(axis=1), n - 1)
            pick = np.where(open_[rows, pick], pick, np.argmax(open_, axis=1))
            perms[:, j] = pick
            open_[rows, pick] = False
            evaluator.place(batch, pick)
        return perms, batch.cost

    def search(self, problem: FleetProblem, evaluator: FleetEvaluator) -> np.ndarray:
        """The task order the ant colony finds for ``problem``."""
        n = problem.n_tasks
        best = np.arange(n, dtype=np.intp)
        best_cost = float(evaluator.evaluate(best[None, :])[0][0])
        tau = np.ones((n, n))
        pos = np.arange(n)
        for _ in range(self.iterations):
            perms, cost = self._construct(problem, evaluator, tau)
            k = int(np.argmin(cost))
            if cost[k] < best_cost:
                best, best_cost = perms[k].copy(), float(cost[k])
            tau *= 1.0 - self.evaporation
            tau[pos, perms[k]] += best_cost / max(float(cost[k]), 1e-12)
            tau[pos, best] += 1.0
            np.clip(tau, self.tau_min, self.tau_max, out=tau)
        return best
