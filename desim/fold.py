"""The one way to read a trace: a fold whose handlers are named after the record kinds.

The metrics (:class:`desim.metrics.MetricsFold`), the per-task and per-robot tables
(:class:`desim.export.RunTables`) and the viewer's timeline read records the same way: a
subclass of :class:`TraceFold` defines ``_on_<kind>(self, ev)`` for the kinds it reads
(``_on_leg_start``, ``_on_task_arrived``, ...); :meth:`TraceFold.feed` finds the handler by the
record's type in a table made once per class (a subclass of a record kind gets the handler
of the kind it derives from; a kind nobody reads costs one lookup). The rule of a robot's
busy time, which both the ``utilization`` metric and the robot table's ``busy_s`` follow, is
:class:`BusyTime`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, ClassVar

from desim.trace import (
    EVENT_TYPES,
    ChargeEnd,
    ChargeStart,
    InspectEnd,
    InspectStart,
    LegEnd,
    LegStart,
    TraceEvent,
)

__all__ = ["BUSY_ENDS", "BUSY_STARTS", "BusyTime", "TraceFold"]

#: the records that start and end a robot's busy time: travel, service and charging (not
#: idle, queued at a dock or failed)
BUSY_STARTS: tuple[type[TraceEvent], ...] = (LegStart, InspectStart, ChargeStart)
BUSY_ENDS: tuple[type[TraceEvent], ...] = (LegEnd, InspectEnd, ChargeEnd)


class BusyTime:
    """Each robot's busy time (s): from each start of travel, service or charging to its end.
    An activity already running when a resumed run started counts from the run's start."""

    __slots__ = ("_since", "by_robot", "total_s")

    def __init__(self) -> None:
        self._since: dict[int, float] = {}
        self.by_robot: dict[int, float] = {}
        self.total_s = 0.0

    def start(self, robot: int, t: float) -> None:
        """Robot ``robot`` starts travel, service or charging at ``t`` (s)."""
        self._since[robot] = t

    def end(self, robot: int, t: float, run_start_t: float | None) -> float:
        """Close ``robot``'s activity at ``t``; returns its length (s)."""
        since = self._since.pop(robot, None)
        if since is None:  # running when the (resumed) run started: from the run's start
            since = run_start_t if run_start_t is not None else t
        length = t - since
        by_robot = self.by_robot
        by_robot[robot] = by_robot.get(robot, 0.0) + length
        self.total_s += length
        return length


Handler = Callable[[Any, Any], None]


class TraceFold:
    """Base of the folds over a trace (see the module): ``feed`` one record at a time, in
    order (a recorder listener), or :meth:`read` them all."""

    _handlers: ClassVar[dict[type, Handler | None]]

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls._handlers = {}
        for name, kind in EVENT_TYPES.items():
            handler = getattr(cls, f"_on_{name}", None)
            if handler is not None:
                cls._handlers[kind] = handler

    @classmethod
    def handler_of(cls, kind: type) -> Handler | None:
        """The handler of record type ``kind`` (or of the nearest kind it derives from; None:
        this fold reads no such record). Found once per type, then remembered."""
        table = cls._handlers
        if kind in table:
            return table[kind]
        found = None
        for base in kind.__mro__[1:]:
            if table.get(base) is not None:
                found = table[base]
                break
        table[kind] = found
        return found

    def feed(self, ev: TraceEvent) -> None:
        """Fold one record in."""
        handler = self._handlers.get(type(ev))
        if handler is None and type(ev) not in self._handlers:
            handler = self.handler_of(type(ev))
        if handler is not None:
            handler(self, ev)

    def read(self, events: Iterable[TraceEvent]) -> TraceFold:
        """Fold every record of ``events`` in; returns the fold."""
        for ev in events:
            self.feed(ev)
        return self
