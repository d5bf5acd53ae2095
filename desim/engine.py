"""The SimPy environment of the plant, with events at exact absolute times.

``simpy.Environment.timeout(delay)`` schedules at ``now + delay``, which in floating point need
not equal the absolute time it was computed from. A plant rebuilt from a snapshot at another
instant would then finish the same leg an ulp apart from the original. :class:`PlantEnv.at`
schedules an event at an exact absolute time, with an explicit tie-break ``order`` so that
simultaneous events are processed in a fixed order (time, order, insertion) whoever scheduled
them first (docs/ARCHITECTURE.md habit 5).
"""

from __future__ import annotations

from heapq import heappush

import simpy
from simpy.events import Event, EventPriority

__all__ = ["ORDER_ARRIVAL", "ORDER_FAULT", "ORDER_HORIZON", "ORDER_ROBOT", "At", "PlantEnv"]

ORDER_HORIZON = 0  # the horizon closes before anything else at that instant
ORDER_ARRIVAL = 10  # + 0 routine, + 1 emergent, + 2 deadline checks
ORDER_ROBOT = 1000  # + robot id: the robot's current activity ends
ORDER_FAULT = 1_000_000  # + robot id: a fault strikes


class At(Event):
    """An event that fires at absolute simulated time ``t`` (s)."""

    def __init__(self, env: PlantEnv, t: float, order: int):
        if t < env.now:
            raise ValueError(f"cannot schedule at {t} before now {env.now}")
        self.env = env
        self.callbacks = []
        self._value = None
        self._ok = True
        env.schedule_at(self, t, order)


class PlantEnv(simpy.Environment):
    """A SimPy environment with :meth:`at`.

    SimPy has no public way to schedule at an absolute time (``schedule`` adds a delay to
    ``now``), so :meth:`schedule_at` is the one place that pushes onto the environment's own
    event heap, with the entry layout of ``simpy.Environment.schedule``: (time, priority, event
    id, event). Nothing outside this class touches the heap.
    """

    def at(self, t: float, order: int) -> At:
        """An event at exactly time ``t`` (s), tie-broken by ``order`` (the ``ORDER_*`` values)."""
        return At(self, t, order)

    def restore_clock(self, t: float) -> None:
        """Set the clock of an environment that has nothing scheduled yet to ``t`` (s): the
        one place that sets SimPy's clock other than by running, used when a plant is
        restored from a snapshot (:func:`desim.snapshot.restore_into`). SimPy keeps it in
        ``_now`` and has no public setter."""
        if self._queue:
            raise RuntimeError("restore_clock: events are already scheduled")
        self._now = float(t)

    def schedule_at(self, event: Event, t: float, order: int) -> None:
        """Schedule ``event`` at exactly time ``t`` with tie-break ``order``."""
        heappush(self._queue, (t, EventPriority(order), next(self._eid), event))
