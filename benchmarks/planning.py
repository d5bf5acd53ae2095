"""Planning benchmark: our A* vs networkx, distance fields vs bare SciPy, caches, OMPL.

Run from the repository root::

    python benchmarks/planning.py [--rows N] [--ompl-rows M]

All figures come from one run on the same queries: the first N rows (default 200) of
den520d-random-1.scen and of Berlin_1_256-random-1.scen. Times are CPU time of this process
(``time.process_time``), so other load on the machine disturbs them less than wall time.
The last line is ``ratio: <speed-up of planning.astar over networkx.astar_path>``.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path as FsPath

import networkx as nx
import numpy as np
from scipy.sparse.csgraph import dijkstra

HERE = FsPath(__file__).resolve().parent
ROOT = HERE.parent
# This file is named planning.py: keep its own folder off sys.path so that "import planning"
# finds the package, not this script.
sys.path[:] = [p for p in sys.path if FsPath(p or ".").resolve() != HERE]
sys.path.insert(0, str(ROOT))

from planning import (  # noqa: E402 - after the sys.path line, so a source checkout works
    Cell,
    DistanceCache,
    OmplPlanner,
    astar,
    distance_field,
    largest_component,
    read_map,
    read_scen,
)
from planning.jps import jump_tables  # noqa: E402
from planning.search import _plain_tables  # noqa: E402

DATA = ROOT / "tests" / "data" / "movingai"
SETS = [
    ("den520d.map", "den520d-random-1.scen"),
    ("Berlin_1_256.map", "Berlin_1_256-random-1.scen"),
]


def networkx_graph(grid) -> nx.Graph:
    """The same graph as grid.csgraph(), with (row, col) nodes and 'weight' in metres."""
    g = nx.Graph()
    coo = grid.csgraph().tocoo()
    w = grid.width
    for i, j, d in zip(coo.row.tolist(), coo.col.tolist(), coo.data.tolist(), strict=True):
        if i < j:
            g.add_edge(divmod(i, w), divmod(j, w), weight=d)
    return g


def octile(a, b) -> float:
    dy, dx = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dx, dy) + (math.sqrt(2) - 1) * min(dx, dy)


def _timed(fn, rows):
    t0 = time.process_time()
    out = [fn(r) for r in rows]
    return out, time.process_time() - t0


def bench_astar(loaded, rows_n: int) -> float:
    """Per-query CPU time of astar() (jump points), plain A* and networkx.astar_path."""
    totals = {"jps": 0.0, "plain": 0.0, "networkx": 0.0}
    n = 0
    for name, grid, rows in loaded:
        rows = rows[:rows_n]
        t0 = time.process_time()
        jump_tables(grid)
        jps_tables_s = time.process_time() - t0
        t0 = time.process_time()
        _plain_tables(grid)
        plain_tables_s = time.process_time() - t0
        t0 = time.process_time()
        graph = networkx_graph(grid)
        build_s = time.process_time() - t0
        ours, t_jps = _timed(lambda r, g=grid: astar(g, r.start, r.goal), rows)
        plain, t_plain = _timed(lambda r, g=grid: astar(g, r.start, r.goal, method="plain"), rows)
        theirs, t_nx = _timed(
            lambda r, g=graph: nx.astar_path(g, tuple(r.start), tuple(r.goal), octile, "weight"),
            rows,
        )
        nx_len = [nx.path_weight(graph, p, "weight") for p in theirs]
        worst = max(
            max(abs(p.length_m - q), abs(pp.length_m - q))
            for p, pp, q in zip(ours, plain, nx_len, strict=True)
        )
        worst_file = max(
            abs(p.length_m - r.optimal_length) for p, r in zip(ours, rows, strict=True)
        )
        k = len(rows)
        print(
            f"astar {name}: {k} queries, astar() {t_jps / k * 1e3:.3f} ms/query, plain A* "
            f"{t_plain / k * 1e3:.2f} ms/query, networkx.astar_path {t_nx / k * 1e3:.2f} ms/query; "
            f"speed-up astar() {t_nx / t_jps:.1f}x, plain {t_nx / t_plain:.2f}x "
            f"(max length difference to networkx {worst:.1e}, to the .scen column {worst_file:.1e}; "
            f"one-off tables: jump {jps_tables_s * 1e3:.0f} ms, plain {plain_tables_s * 1e3:.0f} ms, "
            f"networkx graph {build_s:.2f} s)"
        )
        totals["jps"] += t_jps
        totals["plain"] += t_plain
        totals["networkx"] += t_nx
        n += k
    ratio = totals["networkx"] / totals["jps"]
    print(
        f"astar total: {n} queries, astar() {totals['jps'] / n * 1e3:.3f} ms/query, plain A* "
        f"{totals['plain'] / n * 1e3:.2f} ms/query, networkx {totals['networkx'] / n * 1e3:.2f} "
        f"ms/query; speed-up astar() {ratio:.1f}x, plain A* "
        f"{totals['networkx'] / totals['plain']:.2f}x"
    )
    return ratio


def _best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times), statistics.median(times)


def bench_field(name, grid, source: Cell, repeat: int = 30) -> None:
    graph = grid.csgraph()
    idx = grid.flat_index(source)
    distance_field(grid, source)  # warm: the graph is built once per grid
    ref_min, ref_med = _best_of(lambda: dijkstra(graph, indices=idx), repeat)
    our_min, our_med = _best_of(lambda: distance_field(grid, source), repeat)
    same = np.array_equal(distance_field(grid, source).ravel(), dijkstra(graph, indices=idx))
    print(
        f"distance field {name} ({grid.height}x{grid.width}, source {tuple(source)}): "
        f"ours {our_med * 1e3:.2f} ms (min {our_min * 1e3:.2f}), scipy dijkstra "
        f"{ref_med * 1e3:.2f} ms (min {ref_min * 1e3:.2f}), ratio {our_med / ref_med:.2f} "
        f"(median of {repeat}; identical values: {same})"
    )


def bench_cache(grid, points: int = 50, docks: int = 4, seed: int = 0) -> None:
    mask = largest_component(grid)
    cells = np.argwhere(mask)
    rng = np.random.default_rng(seed)
    chosen = [
        Cell(*map(int, cells[i])) for i in rng.choice(len(cells), points + docks, replace=False)
    ]
    cache = DistanceCache(grid)
    t0 = time.process_time()
    cache.precompute(chosen)
    took = time.process_time() - t0
    print(
        f"distance cache den520d: {points} points + {docks} docks, precompute {took * 1e3:.0f} ms "
        f"({took / len(chosen) * 1e3:.2f} ms/field), {cache.nbytes / 2**20:.1f} MiB "
        f"({cache.nbytes} bytes)"
    )


def bench_ompl(loaded, rows_n: int) -> None:
    for kind in ("plan", "smooth"):
        ratios, seconds, failed = [], 0.0, 0
        for _, grid, rows in loaded:
            planner = OmplPlanner(grid, "RRTConnect", margin_m=0.2, seed=0)
            for r in rows[:rows_n]:
                exact = astar(grid, r.start, r.goal)
                t0 = time.process_time()
                p = planner.plan(r.start, r.goal) if kind == "plan" else planner.smooth(exact)
                seconds += time.process_time() - t0
                if p is None:
                    failed += 1
                    continue
                ratios.append(p.length_m / exact.length_m)
        ratios_a = np.array(ratios)
        within = float(np.mean(np.abs(ratios_a - 1.0) <= 0.05))
        not_longer = float(np.mean(ratios_a <= 1.05))
        label = "RRTConnect plan + simplify" if kind == "plan" else "smooth(A* path)"
        print(
            f"ompl {label}: {len(ratios)} paths ({failed} failed), length / exact A* length: "
            f"median {np.median(ratios_a):.4f}, min {ratios_a.min():.4f}, max {ratios_a.max():.4f}, "
            f"within 5%: {within:.1%}, at most 5% longer: {not_longer:.1%}, {seconds / max(len(ratios) + failed, 1) * 1e3:.1f} ms/query"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=200, help="rows per scenario file")
    ap.add_argument("--ompl-rows", type=int, default=None, help="rows per file for OMPL")
    args = ap.parse_args()
    loaded = []
    for map_name, scen_name in SETS:
        grid = read_map(DATA / map_name)
        loaded.append((map_name.removesuffix(".map"), grid, read_scen(DATA / scen_name, grid)))
    ratio = bench_astar(loaded, args.rows)
    berlin = loaded[1]
    bench_field(berlin[0], berlin[1], berlin[2][0].goal)
    bench_cache(loaded[0][1])
    bench_ompl(loaded, args.ompl_rows if args.ompl_rows is not None else args.rows)
    print(f"ratio: {ratio:.2f}")


if __name__ == "__main__":
    main()
