"""Graphs over named points (inspection points, docks) and closed patrol tours."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import networkx as nx
from networkx.algorithms.approximation import christofides, traveling_salesman_problem

from .fields import DistanceCache
from .grid import Cell


def point_graph(cache: DistanceCache, nodes: Mapping[str, Cell]) -> nx.Graph:
    """Complete graph over ``nodes`` with edge attribute ``length_m`` = exact path length.

    Nodes are added in the mapping's order with attribute ``cell``; a pair that is not
    connected on the grid gets no edge. The fields of all nodes are computed in one batch
    (and stay in ``cache``).
    """
    names = list(nodes)
    cells = [Cell(int(nodes[n][0]), int(nodes[n][1])) for n in names]
    cache.precompute(cells)
    graph = nx.Graph()
    for name, cell in zip(names, cells, strict=True):
        graph.add_node(name, cell=cell)
    for i, a in enumerate(names):
        field = cache.field(cells[i])
        for j in range(i + 1, len(names)):
            d = float(field[cells[j]])
            if math.isfinite(d):
                graph.add_edge(a, names[j], length_m=d)
    return graph


def patrol_tour(graph: nx.Graph, nodes: Sequence[str] | None = None) -> list[str]:
    """A closed tour over ``nodes`` (default: all nodes, in graph order), shortest-ish.

    Uses ``networkx.algorithms.approximation.traveling_salesman_problem`` with
    ``method=christofides`` (at most 1.5x the optimal tour on metric lengths such as
    :func:`point_graph`'s) and weight ``length_m``. The tour starts and ends at the first
    node (``tour[0] == tour[-1]``) and visits every other node exactly once: if networkx
    expands an edge into a shortest path through another node (exact ties in length),
    repeated visits are shortcut, which cannot lengthen a metric tour. Deterministic: the
    result depends only on the graph's node and edge order. Raises ``ValueError`` if the
    nodes are not all mutually reachable.
    """
    order = list(graph.nodes) if nodes is None else list(dict.fromkeys(nodes))
    missing = [n for n in order if n not in graph]
    if missing:
        raise ValueError(f"nodes not in the graph: {missing}")
    if len(order) <= 1:
        return order
    if len(order) == 2:
        if not graph.has_edge(*order):
            raise ValueError(f"{order[0]!r} and {order[1]!r} are not connected")
        return [order[0], order[1], order[0]]
    sub = graph.subgraph(order)
    if not nx.is_connected(sub) or sub.number_of_edges() < len(order) * (len(order) - 1) // 2:
        raise ValueError("patrol_tour needs every pair of nodes connected (length_m edges)")
    raw = traveling_salesman_problem(
        sub, weight="length_m", nodes=order, cycle=True, method=christofides
    )
    seen: dict[str, None] = {}
    for n in raw:
        seen.setdefault(n, None)
    tour = list(seen)
    k = tour.index(order[0])  # start at the first requested node
    tour = tour[k:] + tour[:k]
    return [*tour, tour[0]]


def tour_length_m(graph: nx.Graph, tour: Sequence[str]) -> float:
    """Sum of ``length_m`` along consecutive tour nodes (metres)."""
    return sum(graph[a][b]["length_m"] for a, b in zip(tour, tour[1:], strict=False))
