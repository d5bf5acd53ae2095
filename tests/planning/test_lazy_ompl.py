"""``from planning import Cell`` does not import OMPL; ``planning.OmplPlanner`` still does."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[2]


def _run(code: str) -> str:
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT
    )
    return out.stdout.strip()


def test_importing_planning_does_not_import_ompl():
    code = (
        "import sys; from planning import Cell, astar, DistanceCache; "
        "print('ompl' in sys.modules, 'planning.ompl_adapter' in sys.modules)"
    )
    assert _run(code) == "False False"


def test_planning_without_ompl_installed():
    # an import hook that refuses ompl stands for a machine without the compiled wheel
    code = (
        "import sys\n"
        "class NoOmpl:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'ompl' or name.startswith('ompl.'):\n"
        "            raise ImportError('no ompl here')\n"
        "sys.meta_path.insert(0, NoOmpl())\n"
        "from planning import Cell, OccupancyGrid, astar\n"
        "import numpy as np\n"
        "g = OccupancyGrid(np.ones((3, 3), dtype=bool))\n"
        "print(len(astar(g, Cell(0, 0), Cell(2, 2)).cells))\n"
    )
    assert _run(code) == "3"


def test_ompl_names_resolve_on_first_use():
    import planning

    assert planning.PLANNERS == ("RRTConnect", "RRTstar", "PRMstar")
    assert planning.OmplPlanner.__module__ == "planning.ompl_adapter"
