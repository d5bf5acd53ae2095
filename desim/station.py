"""Station semantics: the map, inspection points, docks and equipment (MODEL.md section 3).

Station layouts are text files in the project's own legend, one character per cell; lines
starting with ``;`` are comments:

=====  ==============================================  =========
char   meaning                                         robots
=====  ==============================================  =========
``#``  perimeter fence                                 blocked
``G``  gate in the fence                               passable
``.``  open gravel yard                                passable
``=``  paved road / access lane                        passable
``x``  no-go hazard zone (vent stack, blow-down area)  blocked
``D``  robot dock / charger (one robot at a time)      passable
``p``  inspection point, beside its equipment          passable
``F``  inlet filter-separator                          blocked
``M``  metering skid                                   blocked
``R``  pressure regulator skid                         blocked
``C``  compressor house                                blocked
``O``  odorization unit                                blocked
``P``  pipe rack                                       blocked
``K``  control room building                           blocked
``V``  valve manifold / emergency shutdown valves      blocked
``H``  line heater                                     blocked
``T``  storage tank                                    blocked
=====  ==============================================  =========

A point's equipment is the most frequent equipment among its 8 neighbours (ties: the first in
the order N, S, W, E, NW, NE, SW, SE). On a MovingAI map, points and docks are drawn without
replacement from the largest connected component with the scenario's ``layout`` RNG stream, and
points get equipment kinds from ``station.point_kinds`` in turn.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from desim.errors import ScenarioError
from desim.rng import stream
from desim.scenario import Scenario
from planning import (
    Cell,
    DistanceCache,
    FieldStore,
    MapFormatError,
    OccupancyGrid,
    connected_components,
    default_store,
    largest_component,
    read_map,
)
from planning.fields import ROW_EVERY
from planning.fieldstore import budget_from_env

__all__ = ["EQUIPMENT", "InspectionPoint", "StationMap", "build_station", "parse_layout"]

EQUIPMENT: dict[str, str] = {
    "F": "filter",
    "M": "meter",
    "R": "regulator",
    "C": "compressor",
    "O": "odorizer",
    "P": "pipe_rack",
    "K": "control_room",
    "V": "valve",
    "H": "heater",
    "T": "tank",
}
PASSABLE = frozenset(".=GDp")
BLOCKED = frozenset("#x") | frozenset(EQUIPMENT)
_NEIGHBOUR_ORDER = ((-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclass(frozen=True)
class InspectionPoint:
    """An inspection point: where a robot stands to inspect one piece of equipment."""

    id: int
    cell: Cell
    equipment: str
    weight: float
    task_kinds: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class StationMap:
    """The station a scenario runs on: the grid, the legend rows, points, docks, distances."""

    grid: OccupancyGrid
    legend: tuple[str, ...]
    points: tuple[InspectionPoint, ...]
    docks: tuple[Cell, ...]
    distances: DistanceCache
    source: str

    def dock_distance(self, cell: Cell) -> tuple[float, int]:
        """(metres, dock index) of the nearest dock from ``cell``; ties by dock index.

        Read from one table of every cell's nearest dock, made from the docks' fields on first
        use (the same values as comparing the fields one by one); the answers for the cells
        asked for are remembered (a plant asks for its points' again and again)."""
        memo = self.__dict__.get("_dock_distance_memo")
        if memo is None:
            memo = self.__dict__["_dock_distance_memo"] = {}  # frozen dataclass: beside it
        found = memo.get(cell)
        if found is None:
            dist, which = self._nearest_dock()
            if len(memo) >= 1 << 16:
                memo.clear()
            found = memo[cell] = (float(dist[cell]), int(which[cell]))
        return found

    def _nearest_dock(self) -> tuple[np.ndarray, np.ndarray]:
        table = self.__dict__.get("_nearest_dock_table")
        if table is None:
            best = np.full(self.grid.shape, np.inf)
            which = np.full(self.grid.shape, -1, dtype=np.int32)
            for i, dock in enumerate(self.docks):
                f = self.distances.field(dock)
                closer = f < best  # strict: a tie keeps the lower dock index
                best[closer] = f[closer]
                which[closer] = i
            best.flags.writeable = which.flags.writeable = False
            table = (best, which)
            self.__dict__["_nearest_dock_table"] = table  # frozen dataclass: cache beside it
        return table


def parse_layout(text: str, source: str) -> tuple[tuple[str, ...], list[tuple[int, str]]]:
    """Grid rows of a layout file (comments dropped); raises ScenarioError naming file and line."""
    rows: list[str] = []
    linenos: list[int] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        if line.startswith(";") or (not line.strip() and not rows):
            continue
        rows.append(line)
        linenos.append(lineno)
    while rows and not rows[-1].strip():
        rows.pop()
        linenos.pop()
    if not rows:
        raise ScenarioError(f"{source}: layout has no grid rows")
    width = len(rows[0])
    legend = PASSABLE | BLOCKED
    for row, lineno in zip(rows, linenos, strict=True):
        if len(row) != width:
            raise ScenarioError(f"{source}:{lineno}: row has {len(row)} cells, expected {width}")
        bad = sorted(set(row) - legend)
        if bad:
            raise ScenarioError(
                f"{source}:{lineno}: unknown layout character {bad[0]!r} (legend: {''.join(sorted(legend))})"
            )
    return tuple(rows), list(zip(linenos, rows, strict=True))


def _point_equipment(rows: tuple[str, ...], r: int, c: int) -> str | None:
    found: Counter[str] = Counter()
    first: dict[str, int] = {}
    for order, (dr, dc) in enumerate(_NEIGHBOUR_ORDER):
        rr, cc = r + dr, c + dc
        if 0 <= rr < len(rows) and 0 <= cc < len(rows[0]) and rows[rr][cc] in EQUIPMENT:
            kind = EQUIPMENT[rows[rr][cc]]
            found[kind] += 1
            first.setdefault(kind, order)
    if not found:
        return None
    return min(found, key=lambda k: (-found[k], first[k]))


def _kinds_for(scenario: Scenario, equipment: str) -> tuple[str, ...]:
    kinds = tuple(
        name
        for name, spec in sorted(scenario.tasks.kinds.items())
        if not spec.equipment or equipment in spec.equipment
    )
    return kinds or tuple(sorted(scenario.tasks.kinds))


def _layout_station(
    scenario: Scenario, path: FsPath
) -> tuple[OccupancyGrid, tuple[str, ...], list, list]:
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise ScenarioError(f"{path}: cannot read layout ({err})") from None
    rows, numbered = parse_layout(text, str(path))
    passable = np.array([[ch in PASSABLE for ch in row] for row in rows], dtype=bool)
    grid = OccupancyGrid(passable, cell_m=scenario.station.cell_m, source=str(path))
    points, docks = [], []
    for (lineno, row), r in zip(numbered, range(len(rows)), strict=True):
        for c, ch in enumerate(row):
            if ch == "D":
                docks.append(Cell(r, c))
            elif ch == "p":
                equipment = _point_equipment(rows, r, c)
                if equipment is None:
                    raise ScenarioError(
                        f"{path}:{lineno}: inspection point at column {c} has no equipment beside it"
                    )
                points.append((Cell(r, c), equipment))
    return grid, rows, points, docks


def _movingai_station(
    scenario: Scenario, path: FsPath
) -> tuple[OccupancyGrid, tuple[str, ...], list, list]:
    try:
        grid = read_map(path)
    except MapFormatError as err:
        raise ScenarioError(str(err)) from None
    except OSError as err:
        raise ScenarioError(f"{path}: cannot read map ({err})") from None
    if scenario.station.cell_m != grid.cell_m:
        grid = OccupancyGrid(grid.passable, cell_m=scenario.station.cell_m, source=grid.source)
    spec = scenario.station
    free = np.flatnonzero(largest_component(grid).ravel())
    need = spec.n_points + spec.n_docks
    if need > free.size:
        raise ScenarioError(
            f"station.n_points: {need} points and docks do not fit in {free.size} reachable cells"
        )
    chosen = stream(scenario.seed, "layout").choice(free, size=need, replace=False)
    cells = [Cell(*divmod(int(i), grid.width)) for i in chosen]
    docks = sorted(cells[: spec.n_docks])
    kinds = spec.point_kinds
    points = [(cell, kinds[i % len(kinds)]) for i, cell in enumerate(sorted(cells[spec.n_docks :]))]
    legend = tuple("".join("." if ok else "@" for ok in row) for row in grid.passable)
    return grid, legend, points, docks


def _field_store(grid: OccupancyGrid, setting: FieldStore | str | None) -> FieldStore | None:
    if setting is None or isinstance(setting, FieldStore):
        return setting
    if setting.strip().lower() in ("off", "none"):
        return None
    if not setting.strip():  # Path("") is the working directory: never a store by accident
        raise ValueError("field_store: an empty path (None or 'off' for no store)")
    try:
        if setting == "auto":
            return default_store(grid, ROW_EVERY)
        return FieldStore(FsPath(setting).expanduser(), grid, ROW_EVERY, budget_from_env())
    except ValueError as err:  # a bad GASTWIN_FIELD_STORE_MIB
        raise ScenarioError(str(err)) from None


def build_station(scenario: Scenario, field_store: FieldStore | str | None = "auto") -> StationMap:
    """Read the scenario's layout or map, place points and docks, check reachability.

    ``field_store``: where the distance cache reads and writes fields across runs
    (:mod:`planning.fieldstore`): ``"auto"`` the default store (``GASTWIN_FIELD_STORE``, else
    the user cache directory; only on grids of at least 65,536 cells), ``None`` or ``"off"``
    none, a directory path or a :class:`FieldStore` that one. It changes no result."""
    spec = scenario.station
    if spec.layout is not None:
        path = scenario.resolve(spec.layout, "layouts")
        grid, legend, raw_points, docks = _layout_station(scenario, path)
        field_name = "station.layout"
    else:
        path = scenario.resolve(spec.map, "maps")  # type: ignore[arg-type]
        grid, legend, raw_points, docks = _movingai_station(scenario, path)
        field_name = "station.map"
    if not docks:
        raise ScenarioError(f"{path}: {field_name} has no dock")
    if not raw_points:
        raise ScenarioError(f"{path}: {field_name} has no inspection point")
    # fields are computed when first needed (DistanceCache); reachability needs only the
    # connected components: a cell has a finite distance from dock 0 iff it shares its label
    _, labels = connected_components(grid)
    home = labels[docks[0]]
    reachable = (labels == home) & (home >= 0)
    distances = DistanceCache(
        grid,
        budget_bytes=int(spec.field_cache_mib * 1024 * 1024),
        store=_field_store(grid, field_store),
    )
    for i, dock in enumerate(docks):
        if not reachable[dock]:
            raise ScenarioError(
                f"{path}: dock {i} at row {dock.row} col {dock.col} is unreachable from dock 0"
            )
    points = []
    for i, (cell, equipment) in enumerate(raw_points):
        if not reachable[cell]:
            raise ScenarioError(
                f"{path}: inspection point {i} at row {cell.row} col {cell.col} is unreachable from the docks"
            )
        weight = spec.equipment_weights.get(equipment, 1.0)
        points.append(InspectionPoint(i, cell, equipment, weight, _kinds_for(scenario, equipment)))
    return StationMap(grid, legend, tuple(points), tuple(docks), distances, str(path))
