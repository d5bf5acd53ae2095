"""The multi-level task queue Q and the Lyapunov queue values B and D (MODEL.md section 7)."""

from __future__ import annotations

import bisect
from collections.abc import Iterator
from dataclasses import dataclass

from desim.records import Task

__all__ = ["EnergyDeficit", "QueueState", "TaskQueue"]


class TaskQueue:
    """Waiting tasks: one FIFO per priority level 1..K, ordered by (arrival time, id).

    A requeued task keeps its arrival time, so it goes back to its place in arrival order.
    """

    def __init__(self, levels: int):
        self.levels = levels
        self._fifo: list[list[tuple[float, int, Task]]] = [[] for _ in range(levels)]
        self.count = 0  # tasks waiting, all levels (read on the plant's hot path)

    def push(self, task: Task) -> None:
        """Add a waiting task at the end of its priority level."""
        bisect.insort(self._fifo[task.priority - 1], (task.arrival_t, task.id, task))
        self.count += 1

    def remove(self, task: Task) -> None:
        """Take a task out of Q (assigned or dropped)."""
        fifo = self._fifo[task.priority - 1]
        i = bisect.bisect_left(fifo, (task.arrival_t, task.id))
        if i == len(fifo) or fifo[i][2] is not task:
            raise KeyError(f"task {task.id} is not waiting")
        del fifo[i]
        self.count -= 1

    def __len__(self) -> int:
        return self.count

    def __bool__(self) -> bool:
        return self.count > 0

    def lengths(self) -> tuple[int, ...]:
        """(Q_1, ..., Q_K)."""
        return tuple(len(f) for f in self._fifo)

    def ordered(self) -> Iterator[Task]:
        """Waiting tasks by (priority desc, arrival asc, id): the candidate order."""
        for fifo in reversed(self._fifo):
            for _, _, task in fifo:
                yield task

    def first(self, n: int) -> list[Task]:
        """The first ``n`` tasks in candidate order (all of them for a negative ``n``)."""
        if n < 0:
            return list(self.ordered())
        out: list[Task] = []
        for fifo in reversed(self._fifo):
            if fifo:
                out += [entry[2] for entry in fifo[: n - len(out)]]
                if len(out) >= n:
                    break
        return out


class EnergyDeficit:
    """The energy-deficit virtual queue D(t+1) = max(D(t) + E(t) - E_bar, 0), per slot.

    Energy is added as it is accounted (at the end of a leg, an inspection, an idle stretch);
    each slot closes at a multiple of ``slot_s``. Within a slot, :meth:`value` gives the
    provisional max(D + E_so_far - E_bar * elapsed/slot, 0): a pure function of the energy
    accounted so far, independent of when it is asked.
    """

    def __init__(self, budget_wh_per_slot: float, slot_s: float):
        self.budget = budget_wh_per_slot
        self.slot_s = slot_s
        self.closed = 0.0  # D at the start of the current slot
        self.slot = 0  # index of the current slot
        self.pending_wh = 0.0  # energy accounted in the current slot

    def _advance(self, t: float) -> None:
        slot = int(t // self.slot_s)
        if self.slot < slot:
            # close the current slot, then the empty ones in between at once
            self.closed = max(self.closed + self.pending_wh - self.budget, 0.0)
            self.closed = max(self.closed - self.budget * (slot - self.slot - 1), 0.0)
            self.pending_wh = 0.0
            self.slot = slot

    def add(self, t: float, wh: float) -> None:
        """Account ``wh`` of energy used at time ``t`` (s) into the deficit."""
        self._advance(t)
        self.pending_wh += wh

    def value(self, t: float) -> float:
        """The deficit D (Wh) at time ``t`` (s); the slots that ended before ``t`` are closed."""
        self._advance(t)
        frac = (t - self.slot * self.slot_s) / self.slot_s
        return max(self.closed + self.pending_wh - self.budget * frac, 0.0)

    def state(self) -> tuple[float, int, float]:
        """The deficit as plain data (for snapshots)."""
        return (self.closed, self.slot, self.pending_wh)

    def restore(self, state: tuple[float, int, float]) -> None:
        """Set the deficit from :meth:`state`'s data."""
        self.closed, self.slot, self.pending_wh = float(state[0]), int(state[1]), float(state[2])


@dataclass(frozen=True, slots=True)
class QueueState:
    """theta(t) = (Q_1..Q_K, B, D) plus the running totals the interval cost needs.

    ``energy_wh``: energy consumed so far (Wh). ``backlog_min``: integral of B over time
    (task-minutes) so far; ``C[t, t') = alpha * dE + beta * phi * d(backlog_min)``.
    """

    t: float
    q: tuple[int, ...]
    backlog: int
    energy_deficit: float
    energy_wh: float
    backlog_min: float

    @property
    def waiting(self) -> int:
        """Tasks waiting in Q, all levels."""
        return sum(self.q)
