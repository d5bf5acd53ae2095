#!/usr/bin/env python3
"""Generate (and check) the ASCII natural-gas station yard layouts.

Writes
    desim/data/layouts/gas_station.txt          80 x 60   (1 m cells)
    desim/data/layouts/gas_station_complex.txt  160 x 120 (1 m cells)

The layouts are drawn from the readable tables below (roads, hazard boxes,
equipment blocks with their inspection points, docks, gates) and painted onto
a grid in a fixed order, so the output is fully deterministic. Edit a table,
re-run ``python tools/make_layouts.py`` and the checker at the end tells you
whether the result is still valid.

File format
    Lines starting with ';' are comments, then exactly H lines of exactly W
    characters (LF line endings, no trailing spaces, no tabs). Row 0 is the
    first map line (north), column 0 the first character (west).

Coordinates in the tables are (row, col, height, width) of a rectangle, with
row/col the north-west corner, all in cells (= metres).

Inspection points of a block are given as a short spec string such as
``"W E N.25 N.75 SE"``: a side letter N/S/W/E followed by an optional fraction
(0..1, default 0.5) along that side, or a corner NW/NE/SW/SE. The point is put
on the cell just outside the block, so it is always 8-adjacent to it.
"""

from __future__ import annotations

import sys
from collections import Counter
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from desim.station import BLOCKED, EQUIPMENT, PASSABLE

REPO = Path(__file__).resolve().parents[1]
OUT_DIR = REPO / "desim" / "data" / "layouts"

# --------------------------------------------------------------------------
# legend
# --------------------------------------------------------------------------
FENCE, GATE, GRAVEL, ROAD, HAZARD, DOCK, POINT = "#", "G", ".", "=", "x", "D", "p"
# one legend for the project: the characters and equipment kinds of desim/station.py
LEGAL = PASSABLE | BLOCKED

# the legend as it is written at the head of each generated file
LEGEND_LINES = [
    "legend: # fence  G gate  . gravel  = road  x no-go hazard  D dock/charger",
    "        p inspection point (8-adjacent to its equipment)",
    "        equipment (blocked): F filter-separator  M metering skid  R regulator skid",
    "        C compressor house  O odorization  P pipe rack  K control room",
    "        V valve manifold / ESD  H heater  T tank / pig receiver",
    "passable: G . = D p     blocked: # x and all equipment",
]


# --------------------------------------------------------------------------
# layout 1: gas_station.txt (80 x 60), one process train with duty/standby
# filter-separators and heaters, gas flows west -> east north of the central
# road; compressor, control room, docks, tanks and the vent stack south of it.
# --------------------------------------------------------------------------
SMALL = {
    "name": "gas_station",
    "title": "natural-gas station yard, single train",
    "width": 80,
    "height": 60,
    # gates: (row, col, h, w) on the fence
    "gates": [
        (59, 38, 1, 3),  # main vehicle gate, south fence
        (29, 79, 2, 1),  # emergency exit, east fence
    ],
    # roads (3 m wide ring road + central cross road + gate spur)
    "roads": [
        (3, 3, 3, 74),  # north lane
        (52, 3, 3, 74),  # south lane
        (3, 3, 52, 3),  # west lane
        (3, 74, 52, 3),  # east lane
        (28, 3, 3, 76),  # central cross road, runs to the east emergency gate
        (55, 38, 4, 3),  # spur to the main gate
    ],
    # no-go zones: vent stack and blow-down area
    "hazards": [
        (40, 63, 7, 7, "vent stack / blow-down no-go zone"),
    ],
    # equipment: (kind, row, col, h, w, points, label)
    "blocks": [
        # inlet: pig receiver and ESD valve manifold at the west fence
        ("T", 22, 7, 3, 8, "E N.3", "pig receiver"),
        ("V", 9, 9, 10, 4, "W.3 W.7 E.5", "inlet ESD valve manifold"),
        # main pipe rack (walk-under gaps at cols 30-32 and 49-51)
        ("P", 16, 16, 2, 14, "W", "main pipe rack, west"),
        ("P", 16, 33, 2, 16, "N", "main pipe rack, middle"),
        ("P", 16, 52, 2, 12, "E", "main pipe rack, east"),
        # filter-separators, duty (north of rack) and standby (south)
        ("F", 10, 18, 3, 6, "W E N", "filter-separator F-101"),
        ("F", 21, 18, 3, 6, "W E", "filter-separator F-102"),
        # water-bath heaters, duty / standby
        ("H", 9, 28, 4, 8, "W E N", "water-bath heater H-101"),
        ("H", 20, 28, 4, 8, "W E", "water-bath heater H-102"),
        # metering skid with two ultrasonic meter runs
        ("M", 9, 40, 4, 10, "W E N.25 N.75", "ultrasonic metering skid M-101"),
        ("T", 21, 42, 3, 4, "W E", "filter drain tank"),
        # pressure-reduction skid (active + monitor regulators, two runs)
        ("R", 9, 54, 4, 8, "W E N", "pressure-reduction skid R-101"),
        # odorization and its odorant tank
        ("O", 21, 54, 3, 5, "W E N", "odorization unit"),
        ("T", 21, 62, 3, 4, "E S", "odorant storage tank"),
        # outlet ESD valves
        ("V", 9, 67, 10, 4, "W E", "outlet ESD valve manifold"),
        # south yard: compressor house with its suction/discharge rack
        ("C", 34, 8, 10, 18, "N.3 N.7 E S.3 S.7", "compressor house"),
        ("P", 34, 29, 10, 2, "N S", "compressor pipe rack"),
        # control room near the main gate
        ("K", 44, 34, 6, 12, "W E S", "control room"),
        # blow-down drum beside the vent stack
        ("T", 33, 63, 3, 6, "N W", "blow-down drum"),
    ],
    # docks / chargers: a row north of the control room
    "docks": [(41, 35), (41, 38), (41, 41), (41, 44)],
    "expect": {"docks": (3, 4), "points": (30, 60)},
}


# --------------------------------------------------------------------------
# layout 2: gas_station_complex.txt (160 x 120), two process trains.
# Train A fills the north band, train B (same table shifted south) the middle
# band, each flowing west -> east across the central north-south road; the
# south band holds two compressor houses, the control room with the main dock
# row, the tank farm and two no-go zones (flare / vent stack and compressor
# blow-down vent).
# --------------------------------------------------------------------------
def train(dr: int, tag: str) -> list[tuple]:
    """One process train; rows are relative to the band top and shifted by dr."""
    t = [
        # pig receiver and inlet ESD valves at the west end
        ("T", 25, 9, 3, 10, "E N.5", f"pig receiver {tag}"),
        ("V", 5, 11, 14, 4, "W.25 W.75 E.5", f"inlet ESD valves {tag}"),
        # main rack of the train (walk-under / road gaps between segments)
        ("P", 14, 19, 2, 25, "W", f"rack {tag}-1"),
        ("P", 14, 47, 2, 29, "N.7", f"rack {tag}-2"),
        ("P", 14, 83, 2, 32, "S.5", f"rack {tag}-3"),
        ("P", 14, 118, 2, 21, "E", f"rack {tag}-4"),
        # filter-separators, 2 x 100 %
        ("F", 7, 21, 4, 8, "W E N", f"filter-separator F-{tag}1"),
        ("F", 19, 21, 4, 8, "W E", f"filter-separator F-{tag}2"),
        # line heaters, 2 x 100 %
        ("H", 6, 33, 5, 10, "W E N", f"line heater H-{tag}1"),
        ("H", 19, 33, 5, 10, "W E", f"line heater H-{tag}2"),
        # metering: ultrasonic skid north, turbine check-meter skid south
        ("M", 6, 48, 5, 14, "W E N.3 N.7", f"ultrasonic metering M-{tag}1"),
        ("M", 19, 50, 4, 10, "W E", f"turbine check meter M-{tag}2"),
        ("T", 20, 65, 3, 5, "E S", f"drain tank {tag}"),
        # pressure reduction, two skids (east of the central road)
        ("R", 6, 86, 5, 12, "W E N", f"pressure-reduction R-{tag}1"),
        ("R", 19, 86, 5, 12, "W E S", f"pressure-reduction R-{tag}2"),
        # odorization and odorant tank
        ("O", 6, 103, 4, 6, "W E N", f"odorization O-{tag}"),
        ("T", 20, 103, 3, 5, "W E", f"odorant tank {tag}"),
        # outlet ESD valves and outlet header manifold
        ("V", 19, 118, 5, 8, "W E", f"outlet valves {tag}"),
        ("T", 25, 128, 3, 10, "W N.5", f"pig launcher {tag}"),
        ("V", 5, 143, 14, 4, "W.3 W.7", f"outlet ESD {tag}"),
    ]
    return [(k, r + dr, c, h, w, pts, lab) for (k, r, c, h, w, pts, lab) in t]


COMPLEX = {
    "name": "gas_station_complex",
    "title": "natural-gas station yard, two trains, two compressor houses",
    "width": 160,
    "height": 120,
    "gates": [
        (119, 78, 1, 4),  # main vehicle gate, south fence
        (38, 159, 3, 1),  # emergency / fire-truck gate, east fence
    ],
    "roads": [
        (3, 3, 3, 154),  # north lane
        (113, 3, 3, 154),  # south lane
        (3, 3, 113, 3),  # west lane
        (3, 154, 113, 3),  # east lane
        (38, 3, 3, 156),  # cross road between train A and B, to the east gate
        (75, 3, 3, 154),  # cross road between train B and the utility band
        (3, 78, 113, 3),  # central north-south road
        (116, 78, 3, 4),  # spur to the main gate
    ],
    "hazards": [
        (97, 138, 9, 9, "flare / vent stack no-go zone"),
        (83, 66, 7, 7, "compressor blow-down vent no-go zone"),
    ],
    "blocks": train(5, "A")
    + train(42, "B")
    + [
        # utility band (rows 78-112), west of the central road
        ("C", 81, 10, 12, 20, "N.25 N.75 W E S.25 S.75", "compressor house C-1"),
        ("C", 81, 35, 12, 20, "N.25 N.75 E S.25 S.75", "compressor house C-2"),
        ("P", 97, 10, 2, 45, "W E", "compressor discharge rack"),
        ("P", 81, 58, 12, 2, "S", "compressor suction rack"),
        ("T", 103, 10, 5, 8, "N E", "compressor lube-oil / condensate tank"),
        ("V", 103, 24, 5, 10, "W E", "compressor station valves"),
        ("T", 103, 40, 5, 5, "N E", "closed drain tank"),
        ("P", 104, 50, 2, 22, "N.5", "utility rack"),
        # east of the central road: control room with docks, tank farm, flare
        ("K", 101, 85, 8, 16, "W E S.3 S.7", "control room / MCC building"),
        ("K", 82, 85, 6, 10, "W E", "workshop / instrument store"),
        ("T", 82, 106, 6, 6, "W E S", "condensate tank TK-1"),
        ("T", 82, 116, 6, 6, "E S", "condensate tank TK-2"),
        ("T", 82, 126, 6, 6, "E S", "condensate tank TK-3"),
        ("P", 92, 106, 2, 26, "W E", "tank farm rack"),
        ("T", 100, 124, 3, 7, "N W", "flare knock-out drum"),
    ],
    "docks": [
        # main dock row north of the control room
        (98, 86),
        (98, 89),
        (98, 92),
        (98, 95),
        (98, 98),
        # satellite docks near the north and middle bands
        (36, 84),
        (72, 84),
    ],
    "expect": {"docks": (6, 8), "points": (80, 140)},
}


# --------------------------------------------------------------------------
# painting
# --------------------------------------------------------------------------
def _rect(g: np.ndarray, r: int, c: int, h: int, w: int, ch: str, allowed: str, what: str) -> None:
    H, W = g.shape
    assert r >= 0 and c >= 0 and r + h <= H and c + w <= W, f"{what}: rectangle outside map"
    sub = g[r : r + h, c : c + w]
    bad = {str(v) for v in np.unique(sub)} - set(allowed)
    assert not bad, f"{what}: overlaps {sorted(bad)} at ({r},{c},{h},{w})"
    sub[...] = ch


def _point_cells(r: int, c: int, h: int, w: int, spec: str) -> list[tuple[int, int]]:
    out = []
    for tok in spec.split():
        corner = {
            "NW": (r - 1, c - 1),
            "NE": (r - 1, c + w),
            "SW": (r + h, c - 1),
            "SE": (r + h, c + w),
        }
        if tok in corner:
            out.append(corner[tok])
            continue
        side, frac = tok[0], float(tok[1:] or 0.5)
        assert side in "NSWE" and 0.0 <= frac <= 1.0, f"bad point spec {tok!r}"
        if side in "NS":
            cc = c + round(frac * (w - 1))
            out.append((r - 1 if side == "N" else r + h, cc))
        else:
            rr = r + round(frac * (h - 1))
            out.append((rr, c - 1 if side == "W" else c + w))
    return out


def build(spec: dict) -> np.ndarray:
    H, W = spec["height"], spec["width"]
    g = np.full((H, W), GRAVEL, dtype="<U1")
    for r, c, h, w in spec["roads"]:
        if h and w:
            _rect(g, r, c, h, w, ROAD, ".=", f"road {(r, c, h, w)}")
    for r, c, h, w, label in spec["hazards"]:
        _rect(g, r, c, h, w, HAZARD, ".", label)
    for kind, r, c, h, w, _pts, label in spec["blocks"]:
        assert kind in EQUIPMENT, f"{label}: unknown kind {kind}"
        _rect(g, r, c, h, w, kind, ".", label)
    for _kind, r, c, h, w, pts, label in spec["blocks"]:
        for pr, pc in _point_cells(r, c, h, w, pts):
            assert g[pr, pc] in ".=", f"{label}: point ({pr},{pc}) lands on {g[pr, pc]!r}"
            g[pr, pc] = POINT
    for r, c in spec["docks"]:
        assert g[r, c] in ".=", f"dock ({r},{c}) lands on {g[r, c]!r}"
        g[r, c] = DOCK
    g[0, :] = g[-1, :] = g[:, 0] = g[:, -1] = FENCE
    for r, c, h, w in spec["gates"]:
        sub = g[r : r + h, c : c + w]
        assert (sub == FENCE).all(), f"gate {(r, c, h, w)} not on the fence"
        sub[...] = GATE
    return g


def write(spec: dict, g: np.ndarray, path: Path) -> None:
    H, W = g.shape
    header = [
        f"{spec['name']}: {spec['title']}",
        f"size: {W} x {H} cells (width x height), 1 cell = 1 m; row 0 = north edge",
        *LEGEND_LINES,
        "generated by tools/make_layouts.py -- edit the tables there, do not hand-edit",
    ]
    lines = [f"; {h}".rstrip() for h in header] + ["".join(row) for row in g]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(("\n".join(lines) + "\n").encode("ascii"))


# --------------------------------------------------------------------------
# checking
# --------------------------------------------------------------------------
N8 = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def read(path: Path | str) -> tuple[list[str], np.ndarray]:
    raw = Path(path).read_bytes()
    assert b"\r" not in raw, "CR found: LF line endings only"
    assert b"\t" not in raw, "tab found"
    text = raw.decode("ascii")
    assert text.endswith("\n"), "file must end with a newline"
    lines = text[:-1].split("\n")
    comments = [ln for ln in lines if ln.startswith(";")]
    body = [ln for ln in lines if not ln.startswith(";")]
    first_body = next(i for i, ln in enumerate(lines) if not ln.startswith(";"))
    assert all(not ln.startswith(";") for ln in lines[first_body:]), "comment after map body"
    for i, ln in enumerate(lines):
        assert ln == ln.rstrip(" "), f"trailing space on line {i + 1}"
    return comments, np.array([list(ln) for ln in body], dtype="<U1")


def grid_graph(g: np.ndarray):
    """Sparse graph over passable cells: 8-connected, cost 1 / sqrt 2, no corner cutting."""
    H, W = g.shape
    pas = np.isin(g, list(PASSABLE))
    idx = -np.ones((H, W), dtype=np.int64)
    idx[pas] = np.arange(int(pas.sum()))
    rows, cols, costs = [], [], []
    for dr, dc in N8:
        r0, r1 = max(0, -dr), H - max(0, dr)
        c0, c1 = max(0, -dc), W - max(0, dc)
        a = pas[r0:r1, c0:c1]
        b = pas[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        ok = a & b
        if dr and dc:  # diagonal: both orthogonal neighbours must be passable
            ok &= pas[r0 + dr : r1 + dr, c0:c1] & pas[r0:r1, c0 + dc : c1 + dc]
        src = idx[r0:r1, c0:c1][ok]
        dst = idx[r0 + dr : r1 + dr, c0 + dc : c1 + dc][ok]
        rows.append(src)
        cols.append(dst)
        costs.append(np.full(src.size, np.sqrt(2.0) if dr and dc else 1.0))
    n = int(pas.sum())
    m = coo_matrix(
        (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )
    return m.tocsr(), idx


def check(path: Path | str, expect: dict | None = None) -> dict:
    """Assert the layout constraints for one file and print a summary."""
    path = Path(path)
    comments, g = read(path)
    H, W = g.shape
    size = next((c for c in comments if c.startswith("; size:")), None)
    assert size is not None, "header has no '; size:' line"
    hw = size.split(":")[1].split("cells")[0].split("x")
    assert (int(hw[0]), int(hw[1])) == (W, H), f"header size {hw} != body {W}x{H}"
    assert all(len(row) == W for row in g), "ragged rows"

    # legend and border
    chars = set(np.unique(g).tolist())
    assert chars <= LEGAL, f"illegal characters {sorted(chars - LEGAL)}"
    border = np.concatenate([g[0], g[-1], g[:, 0], g[:, -1]])
    assert set(border.tolist()) <= {FENCE, GATE}, "border must be all # or G"
    assert (g[1:-1, 1:-1] != FENCE).all() and (g[1:-1, 1:-1] != GATE).all(), (
        "# or G inside the yard"
    )
    assert (g == GATE).any(), "no gate"

    pad = np.pad(g, 1, constant_values=FENCE)

    def neigh(r: int, c: int) -> list[str]:
        return [str(pad[r + 1 + dr, c + 1 + dc]) for dr, dc in N8]

    points = [(int(r), int(c)) for r, c in np.argwhere(g == POINT)]
    docks = [(int(r), int(c)) for r, c in np.argwhere(g == DOCK)]
    per_kind: Counter[str] = Counter()
    for r, c in points:
        nb = neigh(r, c)
        kinds = {k for k in nb if k in EQUIPMENT}
        assert kinds, f"point ({r},{c}) not adjacent to equipment"
        assert len(kinds) == 1, f"point ({r},{c}) adjacent to several kinds {sorted(kinds)}"
        assert HAZARD not in nb, f"point ({r},{c}) adjacent to a hazard cell"
        per_kind[kinds.pop()] += 1
    hz = np.argwhere(g == HAZARD)
    for r, c in docks:
        if len(hz):
            d = np.abs(hz - (r, c)).max(axis=1).min()
            assert d > 3, f"dock ({r},{c}) within {d} cells of a hazard"

    # every equipment kind that is present has at least 2 points
    present = {k for k in EQUIPMENT if (g == k).any()}
    for k in present:
        assert per_kind[k] >= 2, f"kind {k} has only {per_kind[k]} inspection points"

    # blocked features keep >= 2 passable cells between each other (corridors)
    blocked = ~np.isin(g, list(PASSABLE))
    inner = blocked.copy()
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    lab, nlab = ndimage.label(inner, structure=np.ones((3, 3), bool))
    fence = np.isin(g, [FENCE])
    for i in range(1, nlab + 1):
        near = ndimage.binary_dilation(lab == i, structure=np.ones((5, 5), bool))
        others = set(np.unique(lab[near]).tolist()) - {0, i}
        assert not others, f"blocked group {i} has < 2 free cells to group(s) {sorted(others)}"
        assert not (near & fence).any(), f"blocked group {i} has < 2 free cells to the fence"

    # connectivity and distances
    graph, idx = grid_graph(g)
    ncomp, comp = connected_components(graph, directed=False)
    targets = [idx[r, c] for r, c in points + docks]
    tcomps = {int(comp[t]) for t in targets}
    assert len(tcomps) == 1, f"points/docks split over {len(tcomps)} components"
    gates = [idx[r, c] for r, c in np.argwhere(g == GATE)]
    gate_ok = any(int(comp[x]) in tcomps for x in gates)
    assert gate_ok, "no gate reachable from the points"

    src = np.array([idx[r, c] for r, c in points])
    dist = dijkstra(graph, directed=False, indices=src)
    pp = dist[:, src]
    assert np.isfinite(pp).all()
    iu = np.triu_indices(len(src), 1)
    dsrc = np.array([idx[r, c] for r, c in docks])
    dp = dist[:, dsrc]  # points x docks
    nearest_dock = dp.min(axis=1)

    counts = Counter(g.ravel().tolist())
    n_main = int(np.bincount(comp).max())
    summary = {
        "file": str(path.relative_to(REPO) if path.is_relative_to(REPO) else path),
        "width": W,
        "height": H,
        "counts": dict(sorted(counts.items())),
        "points": len(points),
        "points_by_kind": dict(sorted(per_kind.items())),
        "docks": len(docks),
        "blocks": nlab,
        "passable_cells": int(np.isin(g, list(PASSABLE)).sum()),
        "components": ncomp,
        "main_component": n_main,
        "pp_mean": float(pp[iu].mean()),
        "pp_max": float(pp[iu].max()),
        "dock_point_mean": float(nearest_dock.mean()),
        "dock_point_max": float(nearest_dock.max()),
    }
    if expect:
        lo, hi = expect["docks"]
        assert lo <= len(docks) <= hi, f"{len(docks)} docks, expected {lo}-{hi}"
        lo, hi = expect["points"]
        assert lo <= len(points) <= hi, f"{len(points)} points, expected {lo}-{hi}"
        assert present == set(EQUIPMENT), f"missing kinds {sorted(set(EQUIPMENT) - present)}"

    print(f"== {summary['file']}: {W} x {H} (W x H), all checks passed")
    print("   cells: " + "  ".join(f"{k!r}:{v}" for k, v in summary["counts"].items()))
    print(
        f"   passable {summary['passable_cells']} cells, {ncomp} passable component(s), "
        f"largest {n_main}; {nlab} blocked groups (equipment blocks / hazard zones)"
    )
    print(
        f"   inspection points {len(points)}: "
        + "  ".join(f"{k} {EQUIPMENT[k]}:{v}" for k, v in summary["points_by_kind"].items())
    )
    print(f"   docks {len(docks)}: " + " ".join(f"({r},{c})" for r, c in docks))
    print(
        f"   point-to-point shortest path: mean {summary['pp_mean']:.1f} m, max {summary['pp_max']:.1f} m"
        f" over {len(iu[0])} pairs"
    )
    print(
        f"   point-to-nearest-dock: mean {summary['dock_point_mean']:.1f} m,"
        f" max {summary['dock_point_max']:.1f} m"
    )
    return summary


def main() -> int:
    for spec in (SMALL, COMPLEX):
        path = OUT_DIR / f"{spec['name']}.txt"
        write(spec, build(spec), path)
    for spec in (SMALL, COMPLEX):
        check(OUT_DIR / f"{spec['name']}.txt", spec["expect"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
