"""gastwin planning: geometry only (grids, MovingAI files, A*, distance fields, paths).

Imports nothing else of the project. Units: metres for lengths and positions, cells for
MovingAI's own numbers (``ScenarioRow.optimal_length``).

The OMPL adapter (``OmplPlanner``, ``PLANNERS``) is imported on first use, so that
``from planning import Cell`` works without the compiled OMPL wheel.
"""

from typing import TYPE_CHECKING, Any

from .clearance import ClearanceChecker
from .errors import MapFormatError
from .fields import (
    DistanceCache,
    connected_components,
    distance_field,
    largest_component,
    path_from_field,
)
from .fieldstore import FieldStore, default_store
from .grid import MOVES, Cell, OccupancyGrid
from .movingai import ScenarioRow, parse_map, read_map, read_scen, write_map
from .paths import CellRoute, Path
from .search import astar, astar_length
from .smoothing import smooth_path
from .tours import patrol_tour, point_graph, tour_length_m
from .verify import CheckReport, RowCheck, check_rows

if TYPE_CHECKING:
    from .ompl_adapter import PLANNERS, OmplPlanner

_LAZY = {"PLANNERS", "OmplPlanner"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        from . import ompl_adapter

        return getattr(ompl_adapter, name)
    raise AttributeError(f"module 'planning' has no attribute '{name}'")


__all__ = [
    "Cell",
    "CellRoute",
    "CheckReport",
    "ClearanceChecker",
    "DistanceCache",
    "FieldStore",
    "MOVES",
    "MapFormatError",
    "OccupancyGrid",
    "OmplPlanner",
    "PLANNERS",
    "Path",
    "RowCheck",
    "ScenarioRow",
    "astar",
    "astar_length",
    "check_rows",
    "connected_components",
    "default_store",
    "distance_field",
    "largest_component",
    "parse_map",
    "path_from_field",
    "patrol_tour",
    "point_graph",
    "read_map",
    "read_scen",
    "smooth_path",
    "tour_length_m",
    "write_map",
]
