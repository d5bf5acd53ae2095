"""The allocation protocol: what the plant asks at a decision epoch (MODEL.md section 8).

At an epoch one robot decides. It sees up to ``tasks.candidates`` waiting tasks in candidate
order (priority desc, arrival asc, id). Actions ``0..n-1`` take candidate ``a``, ``n`` goes to
charge, ``n+1`` waits until the next event (a task arrival, or ``tasks.wait_s`` at most). The
mask marks empty candidate slots and unreachable or energy-infeasible tasks as invalid.

A *preemptive* decision is offered to a robot busy with a routine task when an alarm arrives
and ``tasks.preempt`` is on: only emergent candidates are valid, and "wait" means carry on.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from desim.frozen import fast_frozen_init

if TYPE_CHECKING:
    from desim.view import PlantView

__all__ = ["Candidate", "Decision"]


@fast_frozen_init
@dataclass(frozen=True, slots=True)
class Candidate:
    """A waiting task as the deciding robot sees it. Distances in m, energies Wh, times s.

    ``energy_margin_wh``: battery left after going there, serving it and reaching the nearest
    dock, minus the reserve (negative: infeasible). ``nearest_other_free_m``: path distance
    from the task to the nearest other idle robot (inf if none). ``deadline_slack_s``: time to
    the deadline minus the estimated travel and service time (inf without deadline).
    """

    task: int
    point: int
    priority: int
    emergent: bool
    age_s: float
    service_s: float
    distance_m: float
    travel_s: float
    energy_margin_wh: float
    nearest_other_free_m: float
    deadline_slack_s: float
    feasible: bool


@fast_frozen_init
@dataclass(frozen=True, eq=False)
class Decision:
    """One decision epoch. ``sim`` is the plant's read-only :class:`~desim.view.PlantView`,
    for allocators that look further (read all robots, fork the twin)."""

    t: float
    robot: int
    candidates: tuple[Candidate, ...]
    mask: np.ndarray
    preemptive: bool
    n_slots: int
    sim: PlantView

    @property
    def charge_action(self) -> int:
        """The action index of "charge" (after the candidate slots)."""
        return self.n_slots

    @property
    def wait_action(self) -> int:
        """The action index of "wait" (the last one)."""
        return self.n_slots + 1

    @property
    def n_actions(self) -> int:
        """Candidate slots plus "charge" and "wait"."""
        return self.n_slots + 2

    def valid_actions(self, mask: np.ndarray | None = None) -> list[int]:
        """The valid actions under ``mask`` (default: the decision's own)."""
        return [int(a) for a in np.flatnonzero(self.mask if mask is None else mask)]

    def conserving_mask(self, charge_below_frac: float | None = None) -> np.ndarray:
        """The mask without "wait" while some candidate task is valid (a work-conserving
        allocator never idles beside feasible work); preemptive decisions keep "wait"
        (carry on). With ``charge_below_frac``, "charge" is also invalid beside valid work
        while the robot's battery is at or above that fraction of its capacity (no trip to
        the dock with a nearly full battery while tasks wait)."""
        mask = self.mask.copy()
        if not self.preemptive and mask[: self.n_slots].any():
            mask[self.wait_action] = False
            if charge_below_frac is not None:
                robot = self.sim.robots[self.robot]
                frac = self.sim.battery_now(robot) / self.sim.scenario.robots.battery_wh
                if frac >= charge_below_frac:
                    mask[self.charge_action] = False
        return mask
