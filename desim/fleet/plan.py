"""The inspection plan as routine tasks: rounds of each planned point, in their allowed hours.

A site's plan (``[[plan]]`` in the fleet file or in a ``--plan FILE``, each a
:class:`~desim.fleet.fleetfile.PlanEntry`) says which points are inspected how often. With a
plan the master's routine tasks come from it (:class:`PlanSchedule`) instead of the
scenario's Poisson schedule (:class:`~desim.fleet.common.TaskSchedule`, the emulation mode,
used when no plan is given). The rules, where the issue left them open:

- **Targets.** An entry names one ``point`` or every point of an ``equipment`` kind; its
  ``kind`` is a routine task kind of the scenario that the point needs (omitted: the point's
  first task kind, in the station's order). A point entry overrides an equipment entry for
  the same (point, kind); two entries of the same sort for one (point, kind) are an error.
- **Rounds.** Round ``k`` of a (point, kind) is due at ``k * interval_h`` from the plan epoch,
  simulated t = 0 (the clock's ``--epoch``; a store keeps it, so a restart keeps the rounds).
- **Allowed hours.** ``hours`` are windows ``[start, end)`` of the hour of the day, UTC, of the
  simulated clock (the epoch's UTC time of day plus t). A round due outside every window is
  released at the start of the next window; rounds released at the same instant are one task
  (the latest), so a night without windows makes one round in the morning, not a backlog.
- **Task.** Released at its release instant with the entry's ``service_s`` and ``priority``
  (omitted: the kind's), the kind's inspection energy, and as deadline the release of the
  same point's next round (a round not done when the next is released is late), or the
  scenario's ``routine_deadline_s`` after release if that is sooner.

Rounds are a pure function of the plan, the station and the epoch's time of day, so a
restarted master replays them to the time its store reached and takes none twice
(:func:`desim.fleet.store.restore` checks the count).
"""

from __future__ import annotations

import hashlib
import heapq
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import TypeAdapter, ValidationError

from desim.fleet.fleetfile import FleetFile, FleetFileError, PlanEntry
from desim.scenario import Scenario, _format_validation, read_toml
from desim.station import StationMap

if TYPE_CHECKING:
    from desim.fleet.master import MasterCore

__all__ = [
    "PlanError",
    "PlanRound",
    "PlanSchedule",
    "choose_plan",
    "day_start_s",
    "load_plan",
    "plan_digest",
    "plan_entries",
    "plan_targets",
    "use_plan",
]

DAY_S = 86_400.0


class PlanError(FleetFileError):
    """A plan that cannot be used: the message is one line naming the file and the entry."""


@dataclass(frozen=True)
class PlanRound:
    """One round of one planned (point, kind): a routine task released at ``t``."""

    t: float  # release (simulated s)
    due_t: float  # when the round was due (k * interval)
    entry: int  # index of the plan entry
    round: int  # k
    point: int
    task_kind: str
    priority: int
    service_s: float
    deadline_t: float | None


@dataclass(frozen=True)
class _Target:
    entry: int
    point: int
    kind: str
    interval_s: float
    priority: int
    service_s: float
    windows: tuple[tuple[float, float], ...]  # seconds of the day, sorted


_ENTRIES = TypeAdapter(tuple[PlanEntry, ...])


def load_plan(path: str | Path) -> tuple[PlanEntry, ...]:
    """The ``[[plan]]`` tables of a TOML file (``--plan FILE``); a file with other top-level
    keys is refused (a fleet file's plan comes with ``--fleet``)."""
    p = Path(path)
    try:
        data = read_toml(p, "file", PlanError)
    except PlanError as err:
        raise PlanError(f"--plan: {err}") from None
    other = sorted(set(data) - {"plan"})
    if other:
        raise PlanError(
            f"--plan: {p}: field '{other[0]}': unknown field (a plan file holds [[plan]] tables "
            "only; a fleet file's plan comes with --fleet)"
        )
    if not data.get("plan"):
        raise PlanError(f"--plan: {p}: no [[plan]] entries")
    try:
        entries = _ENTRIES.validate_python(data["plan"])
    except ValidationError as err:
        raise PlanError(_format_validation(err, f"--plan: {p}").replace("'", "'plan.", 1)) from None
    return entries


def choose_plan(
    plan_file: str | Path | None, fleet: FleetFile | None = None
) -> tuple[tuple[PlanEntry, ...], str]:
    """The command line's plan and the name its errors use: ``--plan FILE``, or the fleet
    file's ``[[plan]]`` (``--fleet``); both with a plan is an error (say which one counts)."""
    if plan_file:
        if fleet is not None and fleet.plan:
            raise PlanError(
                f"--plan: {plan_file}: {fleet.source} has a [[plan]] too; give the plan once"
            )
        return load_plan(plan_file), f"--plan: {plan_file}: plan"
    if fleet is not None and fleet.plan:
        return fleet.plan, f"{fleet.source}: plan"
    return (), "plan"


def plan_entries(plan: FleetFile | Sequence[PlanEntry] | None) -> tuple[PlanEntry, ...]:
    """The entries of a fleet file's plan, or of a list of entries (None: no plan)."""
    if plan is None:
        return ()
    if isinstance(plan, FleetFile):
        return plan.plan
    return tuple(plan)


def plan_targets(
    entries: Sequence[PlanEntry], scenario: Scenario, station: StationMap, source: str = "plan"
) -> list[_Target]:
    """Each planned (point, kind) with its interval, priority, service time and windows;
    :class:`PlanError` for an entry that names what the station or scenario lacks."""
    kinds = scenario.tasks.kinds
    levels = scenario.tasks.levels
    points = station.points
    chosen: dict[tuple[int, str], tuple[bool, int]] = {}  # (point, kind) -> (by point, entry)
    for i, e in enumerate(entries):
        where = f"{source}.{i}"
        if e.point is not None:
            if e.point >= len(points):
                raise PlanError(
                    f"{where}.point: {e.point}: no such inspection point (0..{len(points) - 1})"
                )
            targets = [points[e.point]]
        else:
            targets = [p for p in points if p.equipment == e.equipment]
            if not targets:
                have = ", ".join(sorted({p.equipment for p in points}))
                raise PlanError(
                    f"{where}.equipment: no point of equipment '{e.equipment}' (have: {have})"
                )
        if e.kind is not None and e.kind not in kinds:
            raise PlanError(
                f"{where}.kind: '{e.kind}' is not a routine task kind (have: {', '.join(kinds)})"
            )
        if e.priority is not None and not 1 <= e.priority <= levels:
            raise PlanError(f"{where}.priority: {e.priority} is not in 1..{levels}")
        for p in targets:
            kind = e.kind if e.kind is not None else p.task_kinds[0]
            if kind not in p.task_kinds:
                raise PlanError(
                    f"{where}.kind: point {p.id} ({p.equipment}) needs no '{kind}' "
                    f"(its kinds: {', '.join(p.task_kinds)})"
                )
            by_point = e.point is not None
            prev = chosen.get((p.id, kind))
            if prev is not None and prev[0] == by_point:
                raise PlanError(
                    f"{where}: point {p.id} '{kind}' is planned by {source}.{prev[1]} already"
                )
            if prev is None or by_point:
                chosen[(p.id, kind)] = (by_point, i)
    out = []
    for (point, kind), (_, i) in sorted(chosen.items(), key=lambda kv: (kv[1][1], kv[0])):
        e = entries[i]
        spec = kinds[kind]
        out.append(
            _Target(
                i,
                point,
                kind,
                e.interval_h * 3600.0,
                e.priority if e.priority is not None else spec.priority,
                e.service_s if e.service_s is not None else spec.service_s,
                tuple(sorted((lo * 3600.0, hi * 3600.0) for lo, hi in e.hours)),
            )
        )
    return out


def _release(t: float, windows: tuple[tuple[float, float], ...], day0_s: float) -> float:
    """The first instant >= ``t`` within a window (seconds of the day; none: ``t``)."""
    if not windows:
        return t
    tod = (day0_s + t) % DAY_S
    base = t - tod  # simulated time of this day's midnight
    for lo, hi in windows:
        if lo <= tod < hi:
            return t
        if tod < lo:
            return base + lo
    return base + DAY_S + windows[0][0]


class PlanSchedule:
    """The routine tasks of a plan, round by round (see the module's rules). ``advance(t)``
    gives the rounds released since the last call, in release order (ties: entry, point),
    with the fields the master's tick reads of a scheduled arrival."""

    def __init__(
        self,
        entries: Sequence[PlanEntry],
        scenario: Scenario,
        station: StationMap,
        day0_s: float = 0.0,
        source: str = "plan",
    ):
        self.entries = tuple(entries)
        self.day0_s = float(day0_s) % DAY_S
        self.targets = plan_targets(self.entries, scenario, station, source)
        self.routine_deadline_s = scenario.tasks.routine_deadline_s
        # (release, entry, point, k, target): (entry, point) names one target
        self._heap: list[tuple[float, int, int, int, int]] = []
        for j, tg in enumerate(self.targets):
            rel, k = self._round(tg, 0)
            heapq.heappush(self._heap, (rel, tg.entry, tg.point, k, j))
        self.now = -math.inf

    def _round(self, tg: _Target, k: int) -> tuple[float, int]:
        """(release, k) of the first round >= k, coalesced: the latest round released at the
        same instant stands for them all."""
        rel = _release(k * tg.interval_s, tg.windows, self.day0_s)
        if rel > k * tg.interval_s:
            k2 = int(math.floor(rel / tg.interval_s + 1e-9))
            while k2 > k and _release(k2 * tg.interval_s, tg.windows, self.day0_s) != rel:
                k2 -= 1
            k = max(k, k2)
        while _release((k + 1) * tg.interval_s, tg.windows, self.day0_s) == rel:
            k += 1  # rounds due in the same instant (a window's start): one task
        return rel, k

    def digest(self) -> str:
        """What a store must match to resume this plan (:func:`plan_digest`)."""
        return plan_digest(self.entries)

    def rounds(self, until: float) -> Iterator[PlanRound]:
        """The rounds released up to ``until`` (inclusive), consuming them."""
        heap = self._heap
        while heap and heap[0][0] <= until:
            rel, _entry, _point, k, j = heapq.heappop(heap)
            tg = self.targets[j]
            nxt, k_next = self._round(tg, k + 1)
            heapq.heappush(heap, (nxt, tg.entry, tg.point, k_next, j))
            deadline: float | None = nxt
            if self.routine_deadline_s is not None:
                deadline = min(nxt, rel + self.routine_deadline_s)
            yield PlanRound(
                rel,
                k * tg.interval_s,
                tg.entry,
                k,
                tg.point,
                tg.kind,
                tg.priority,
                tg.service_s,
                deadline,
            )

    def advance(self, t: float) -> list[PlanRound]:
        """The rounds released since the last call, up to ``t``."""
        self.now = max(self.now, t)
        return list(self.rounds(t))


def plan_digest(entries: Sequence[PlanEntry]) -> str:
    """The digest of a plan's entries, for the store's identity (the day's start follows from
    the epoch, which the store checks by itself)."""
    text = json.dumps([e.model_dump(mode="json") for e in entries], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def day_start_s(epoch: datetime) -> float:
    """Seconds since UTC midnight of the instant ``epoch`` (simulated t = 0)."""
    return float(epoch.hour * 3600 + epoch.minute * 60 + epoch.second) + epoch.microsecond / 1e6


def use_plan(
    core: MasterCore, plan: FleetFile | Sequence[PlanEntry] | None, source: str = "plan"
) -> PlanSchedule | None:
    """Make ``core``'s routine tasks those of ``plan`` (a fleet file or a list of entries;
    None or empty: the scenario's Poisson schedule stays). Call it right after building the
    core, before :func:`~desim.fleet.store.restore`; the store's identity takes
    :func:`plan_digest` (``identity_of(..., plan=plan_digest(entries))``)."""
    entries = plan_entries(plan)
    if not entries:
        return None
    if isinstance(plan, FleetFile):
        source = f"{plan.source}: plan"
    schedule = PlanSchedule(
        entries, core.scenario, core.station, day_start_s(core.clock.start), source
    )
    core.schedule = schedule
    return schedule
