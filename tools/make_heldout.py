#!/usr/bin/env python3
"""Generate the held-out evaluation yard ``heldout_yard`` (docs/results/generalisation.md).

Writes ``desim/data/maps/heldout_yard.map`` (96 x 96 cells of 1 m): a yard drawn by
``tools/make_scale.py``'s generator (a fenced square, a lattice of 4 m access roads on a 48 m
pitch, equipment blocks of 4-10 m on a 12 m pitch, cut-off pockets filled in) from the seed
``HELDOUT_SEED`` below. The seed is reserved for evaluation: no training run may draw a
station from it (nor use this map), so that ``heldout_yard`` stays a station no learned
allocator has seen. Its scenario, ``desim/data/scenarios/heldout_yard.toml``, has the heavy
settings of ``pathfinding_heavy`` on this map.

Run ``python tools/make_heldout.py`` from the repository root; ``--check`` only verifies that
the shipped map is what the script writes (exit status 1 if not).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tools"))

from make_scale import Yard, draw_yard  # noqa: E402

from planning import OccupancyGrid, largest_component  # noqa: E402
from planning.movingai import write_map  # noqa: E402

MAPS = REPO / "desim" / "data" / "maps"
#: reserved for evaluation stations (never a training station's seed)
HELDOUT_SEED = 93_000_024
YARD = Yard("heldout_yard", 96, 48, 4, 30, 3, 4)


def render() -> str:
    """The map text of the held-out yard."""
    grid = OccupancyGrid(largest_component(OccupancyGrid(draw_yard(YARD, HELDOUT_SEED))))
    tmp = MAPS / f".{YARD.name}.map.tmp"
    write_map(grid, tmp)
    text = tmp.read_text(encoding="ascii")
    tmp.unlink()
    return text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="compare with the shipped file only")
    args = p.parse_args(argv)
    text = render()
    path = MAPS / f"{YARD.name}.map"
    if args.check:
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            print(f"error: {path.relative_to(REPO)} differs from what tools/make_heldout.py writes")
            return 1
    else:
        path.write_text(text, encoding="utf-8", newline="\n")
    free = text.count(".")
    print(f"{YARD.name}: {YARD.size} x {YARD.size}, {free} free cells ({free / YARD.size**2:.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
