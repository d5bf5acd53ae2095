"""Hypothesis strategies and an independent reference implementation of the motion rules."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
from hypothesis import strategies as st

from planning import OccupancyGrid


@st.composite
def grids(draw, max_side: int = 9, cell_m: float | None = None) -> OccupancyGrid:
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    density = draw(st.sampled_from([0.0, 0.15, 0.3, 0.45]))
    seed = draw(st.integers(0, 2**31 - 1))
    free = np.random.default_rng(seed).random((h, w)) >= density
    size = cell_m if cell_m is not None else draw(st.sampled_from([1.0, 0.5, 2.0]))
    return OccupancyGrid(free, cell_m=size)


def free_cells(grid: OccupancyGrid) -> list[tuple[int, int]]:
    return [tuple(map(int, rc)) for rc in np.argwhere(grid.passable)]


def reference_graph(grid: OccupancyGrid) -> nx.Graph:
    """The MODEL.md rules written out directly (no shared code with planning)."""
    g = nx.Graph()
    h, w = grid.shape
    free = grid.passable
    for r in range(h):
        for c in range(w):
            if not free[r, c]:
                continue
            g.add_node((r, c))
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= rr < h and 0 <= cc < w):
                        continue
                    if not free[rr, cc]:
                        continue
                    if dr and dc and not (free[r + dr, c] and free[r, c + dc]):
                        continue
                    cost = grid.cell_m * (math.sqrt(2) if dr and dc else 1.0)
                    g.add_edge((r, c), (rr, cc), weight=cost)
    return g
