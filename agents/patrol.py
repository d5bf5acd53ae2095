"""Fixed patrol routes: what many sites run today (MODEL.md section 11, a baseline).

The station's inspection points are split among the robots by **contiguous slices of one
closed tour**: :func:`planning.patrol_tour` (networkx Christofides TSP approximation over
:func:`planning.point_graph`, exact path lengths) orders all points, the open tour is cut into
``robots.count`` slices of (nearly) equal point counts (``numpy.array_split``), and robot i
gets slice i. Each robot's own tour is planned once over its share with ``patrol_tour`` and
cached per station and fleet size. Slices of one tour keep each share compact along the yard.
"""

from __future__ import annotations

import numpy as np

from agents.assignment import idle_fallback
from desim.decision import Decision
from desim.scenario import Scenario
from desim.station import StationMap
from planning import patrol_tour, point_graph

__all__ = ["PatrolPolicy", "patrol_shares"]


def patrol_shares(station: StationMap, robots: int) -> list[list[int]]:
    """Each robot's patrol tour (point ids in visiting order, not closed; maybe empty)."""
    names = {str(p.id): p.cell for p in station.points}
    graph = point_graph(station.distances, names)
    tour = patrol_tour(graph)[:-1] if len(names) > 1 else list(names)
    shares: list[list[int]] = []
    for piece in np.array_split(np.array(tour, dtype=object), robots):
        share = [str(x) for x in piece]
        own = patrol_tour(graph, share)[:-1] if len(share) > 1 else share
        shares.append([int(x) for x in own])
    return shares


class PatrolPolicy:
    """Each robot cycles its own fixed tour and serves the waiting tasks it comes to: it goes to
    the next point of its tour (from where it last served) that has a valid candidate task
    there (the first such candidate in candidate order). It breaks off only for alarms
    (priority K, ``emergent``): a valid alarm candidate anywhere is taken first, the nearest
    one. With nothing waiting on its share it stays where it is (the plant has no "go to a
    point" action): it waits, or charges when its battery is below ``robots.auto_charge_frac``
    (with no valid task at all: charge if allowed, else wait, as greedy does). A robot's place
    on its tour starts at the tour point nearest to it. No parameters; shares and tours are
    cached per station (see :func:`patrol_shares`).
    """

    def __init__(self, scenario: Scenario | None = None):
        self._station: StationMap | None = None
        self._shares: list[list[int]] = []
        self._cursor: dict[int, int] = {}

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self._cursor = {}

    def _tours(self, station: StationMap, robots: int) -> list[list[int]]:
        if self._station is not station or len(self._shares) != robots:
            self._shares = patrol_shares(station, robots)
            self._station = station
            self._cursor = {}
        return self._shares

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        sim = decision.sim
        tour = self._tours(sim.station, len(sim.robots))[decision.robot]
        alarms = [
            (c.distance_m, i)
            for i, c in enumerate(decision.candidates)
            if decision.mask[i] and c.emergent
        ]
        if alarms:
            return min(alarms)[1]
        if not tour:
            return idle_fallback(decision)
        if decision.robot not in self._cursor:
            r = sim.robots[decision.robot]
            near = [sim.distance_to(r, sim.station.points[p].cell) for p in tour]
            self._cursor[decision.robot] = int(np.argmin(near))
        at_point: dict[int, int] = {}
        for i, c in enumerate(decision.candidates):
            if decision.mask[i]:
                at_point.setdefault(c.point, i)
        start = self._cursor[decision.robot]
        for k in range(len(tour)):
            j = (start + k) % len(tour)
            if tour[j] in at_point:
                self._cursor[decision.robot] = (j + 1) % len(tour)
                return at_point[tour[j]]
        return idle_fallback(decision)
