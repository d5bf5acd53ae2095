from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

import planning.fields as fields_module
from planning import Cell, DistanceCache, OccupancyGrid, patrol_tour, point_graph, tour_length_m

YARD = OccupancyGrid.from_strings(
    [
        "..........",
        "..@@@.....",
        "..@.......",
        "......@@..",
        "..........",
        "@@@@@@@@@@",
        "....@.....",
    ]
)
POINTS = {
    "p1": Cell(0, 0),
    "p2": Cell(0, 9),
    "p3": Cell(4, 9),
    "p4": Cell(4, 0),
    "p5": Cell(2, 5),
    "dock": Cell(3, 3),
}


def test_precompute_is_one_batched_dijkstra_without_numba(monkeypatch):
    """Without numba (the fallback), fields are float64 rows of one batched scipy call."""
    monkeypatch.setattr(fields_module.kernels, "NUMBA", False)
    calls = []
    real = fields_module.dijkstra

    def counting(*args, **kwargs):
        calls.append(kwargs.get("indices"))
        return real(*args, **kwargs)

    monkeypatch.setattr(fields_module, "dijkstra", counting)
    cache = DistanceCache(YARD)
    cache.precompute(POINTS.values())
    assert len(calls) == 1 and len(calls[0]) == len(POINTS)
    cache.precompute(POINTS.values())  # all cached: no further call
    assert len(calls) == 1
    for c in POINTS.values():
        assert c in cache
    assert cache.nbytes == len(POINTS) * YARD.height * YARD.width * 8


def test_point_graph_edges_are_exact_lengths():
    cache = DistanceCache(YARD)
    nodes = {**POINTS, "cut_off": Cell(6, 0)}
    g = point_graph(cache, nodes)
    assert list(g.nodes) == list(nodes)
    assert g.nodes["p1"]["cell"] == Cell(0, 0)
    assert g.degree("cut_off") == 0
    assert g.number_of_edges() == 15  # complete over the 6 reachable points
    for a, b, d in g.edges(data="length_m"):
        assert d == pytest.approx(cache.path(nodes[a], nodes[b]).length_m)
    assert g["p1"]["p2"]["length_m"] == pytest.approx(9.0)


def test_patrol_tour_closed_deterministic_and_near_optimal():
    g = point_graph(DistanceCache(YARD), POINTS)
    tour = patrol_tour(g)
    assert tour[0] == tour[-1] == "p1"
    assert sorted(tour[:-1]) == sorted(POINTS)
    assert patrol_tour(g) == tour
    best = min(
        tour_length_m(g, ["p1", *perm, "p1"])
        for perm in itertools.permutations([n for n in POINTS if n != "p1"])
    )
    assert tour_length_m(g, tour) <= 1.5 * best + 1e-9
    sub = patrol_tour(g, ["p3", "p1", "dock"])
    assert sub[0] == sub[-1] == "p3" and sorted(sub[:-1]) == ["dock", "p1", "p3"]


def test_patrol_tour_edge_cases():
    g = point_graph(DistanceCache(YARD), {**POINTS, "cut_off": Cell(6, 0)})
    assert patrol_tour(g, []) == []
    assert patrol_tour(g, ["p1"]) == ["p1"]
    assert patrol_tour(g, ["p1", "p2"]) == ["p1", "p2", "p1"]
    with pytest.raises(ValueError, match="connected"):
        patrol_tour(g)
    with pytest.raises(ValueError, match="not in the graph"):
        patrol_tour(g, ["p1", "nowhere"])


def test_collinear_ties_do_not_repeat_nodes():
    line = OccupancyGrid.from_strings(["........"])
    g = point_graph(DistanceCache(line), {f"n{c}": Cell(0, c) for c in (0, 2, 5, 7)})
    tour = patrol_tour(g)
    assert len(tour) == 5 and len(set(tour)) == 4
    assert tour_length_m(g, tour) == pytest.approx(14.0)
    assert math.isclose(g["n0"]["n7"]["length_m"], 7.0)


def test_precompute_with_the_kernel_gives_scipys_fields():
    cache = DistanceCache(YARD)
    cache.precompute(POINTS.values())
    assert len(cache) == len(POINTS) and cache.misses == 0
    for c in POINTS.values():
        ref = fields_module.dijkstra(YARD.csgraph(), directed=True, indices=YARD.flat_index(c))
        assert np.array_equal(cache.field(c), ref.reshape(YARD.shape))
