"""A read-only view of a running plant: what allocators, the viewer and the fleet code read.

Every :class:`~desim.decision.Decision` carries the plant's :class:`PlantView` as
``decision.sim``: an allocator reads the clock, the scenario, the station and its distances,
the robots, the tasks and the queue, and asks the plant's predictions (battery and position
now, when and where a robot is next free), but has no way through the view to change the
plant: it has no setters, no ``env`` and no ``answer``. A search that needs to try actions
forks the plant (:meth:`PlantView.fork`: a new, independent plant). The records it hands out
are the plant's own (copying them at every decision would cost more than most allocators);
``tests/test_layers.py`` forbids writing to them, or to any plant, outside ``desim``.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from desim.activities import RobotFree
    from desim.queues import QueueState
    from desim.records import RobotRecord, Task
    from desim.scenario import Scenario
    from desim.sim import Estimates, Simulation
    from desim.snapshot import Snapshot
    from desim.station import StationMap
    from planning import Cell

__all__ = ["PlantView"]


class PlantView:
    """Read-only access to one plant (``Simulation.view``)."""

    __slots__ = ("_sim", "_tasks")
    _sim: Simulation
    _tasks: Mapping[int, Task]

    def __init__(self, sim: Simulation):
        object.__setattr__(self, "_sim", sim)
        object.__setattr__(self, "_tasks", MappingProxyType(sim.tasks))

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"a PlantView is read-only (cannot set '{name}')")

    def __repr__(self) -> str:
        return f"PlantView({self._sim.scenario.name}, t={self._sim.env.now:g})"

    # ------------------------------------------------------------------ facts
    @property
    def now(self) -> float:
        """The plant's clock (s)."""
        return self._sim.env.now

    @property
    def scenario(self) -> Scenario:
        """The plant's scenario (frozen)."""
        return self._sim.scenario

    @property
    def station(self) -> StationMap:
        """The station (points, docks, grid) and its distance fields (``station.distances``)."""
        return self._sim.station

    @property
    def estimates(self) -> Estimates:
        """What the fleet manager believes of speeds, energies and service times."""
        return self._sim.estimates

    @property
    def horizon_s(self) -> float:
        """The run's horizon (s)."""
        return self._sim.horizon_s

    @property
    def finished(self) -> bool:
        """Whether the plant has reached its horizon."""
        return self._sim.finished

    @property
    def seed(self) -> int:
        """The run's seed."""
        return self._sim.seed

    @property
    def robots(self) -> Sequence[RobotRecord]:
        """The robot records by id (a tuple: the plant's own records, not to be changed)."""
        return tuple(self._sim.robots)

    @property
    def tasks(self) -> Mapping[int, Task]:
        """Every known task by id, read-only (waiting, assigned, in service)."""
        return self._tasks

    @property
    def queue(self) -> QueueView:
        """The waiting tasks Q (read-only: their order, counts by level)."""
        return QueueView(self._sim)

    # ------------------------------------------------------------------ predictions
    def battery_now(self, r: RobotRecord) -> float:
        """Robot ``r``'s battery (Wh) now, from its record and the activity's rate."""
        return self._sim.battery_now(r)

    def position_now(self, r: RobotRecord) -> tuple[float, float]:
        """Where robot ``r`` is now (world x, y in m)."""
        return self._sim.position_now(r)

    def leg_progress_m(self, r: RobotRecord, t: float | None = None) -> float:
        """Metres robot ``r`` has travelled on its current leg at ``t`` (default now)."""
        return self._sim.leg_progress_m(r, t)

    def position_cell(self, r: RobotRecord) -> Cell:
        """The grid cell robot ``r`` stands in now."""
        return self._sim.position_cell(r)

    def robot_free_at(self, r: RobotRecord) -> RobotFree:
        """When, where and with what battery ``r`` will next be free."""
        return self._sim.robot_free_at(r)

    def distance_to(self, r: RobotRecord, cell: Cell) -> float:
        """Shortest path length (m) from where ``r`` is now to ``cell``."""
        return self._sim.distance_to(r, cell)

    def queue_state(self) -> QueueState:
        """theta = (Q, B, D) now (MODEL.md section 7)."""
        return self._sim.queue_state()

    def deficit_now(self) -> float:
        """The energy deficit D (Wh) now, without closing the plant's slots."""
        import copy

        return copy.copy(self._sim.deficit).value(self._sim.env.now)

    # ------------------------------------------------------------------ copies
    def snapshot(self) -> Snapshot:
        """The whole state now as plain frozen data."""
        return self._sim.snapshot()

    def fork(self, **kwargs: Any) -> Simulation:
        """A new, independent plant in this state (:meth:`desim.sim.Simulation.fork`): an
        allocator tries actions on it; nothing it does reaches this plant."""
        return self._sim.fork(**kwargs)


class QueueView:
    """The waiting tasks of a plant, read-only."""

    __slots__ = ("_sim",)

    def __init__(self, sim: Simulation):
        self._sim = sim

    def ordered(self) -> Iterator[Task]:
        """The waiting tasks in candidate order (priority, then arrival)."""
        return self._sim.queue.ordered()

    def first(self, n: int) -> list[Task]:
        """The first ``n`` waiting tasks in candidate order."""
        return self._sim.queue.first(n)

    def lengths(self) -> tuple[int, ...]:
        """Waiting tasks per priority level 1..K."""
        return self._sim.queue.lengths()

    def __len__(self) -> int:
        return len(self._sim.queue)
