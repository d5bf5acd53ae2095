"""Command line: ``python -m planning check|path ...``.

- ``check MAP.map SCEN.scen``: recompute every row's optimal length; print the row count,
  mismatches, maximum error and time per query; exit 1 if any row differs by more than
  ``--tol`` (cells), 0 otherwise.
- ``path MAP.map --from X,Y --to X,Y``: shortest path (A*) or OMPL path between two cells
  (x = column, y = row, as in MovingAI); print its length, optionally write it as CSV with
  columns ``x,y`` (cell coordinates, cell centres are integers) and ``x_m,y_m`` (metres).

Bad input (a malformed file, a missing file, a cell outside the map or blocked) prints one
line ``error: <message>`` to stderr and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import sys
import time
from collections.abc import Sequence
from typing import NoReturn

from .errors import MapFormatError
from .grid import Cell, OccupancyGrid
from .movingai import read_map, read_scen
from .paths import Path
from .search import astar
from .verify import check_rows


def _xy(text: str) -> Cell:
    try:
        x, y = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two integers), got {text!r}") from None
    return Cell(y, x)


class _Parser(argparse.ArgumentParser):
    """An argparse error is one line ``error: ...`` and exit status 2, like every bad input
    (the parser of desim's commands, desim.options.CommandParser, does the same; planning
    imports nothing of ours)."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


class _Help(argparse.HelpFormatter):
    """Each option's help names its default (unless it says it already)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        hidden = default is None or isinstance(default, bool) or default == argparse.SUPPRESS
        if not hidden and action.nargs != 0 and "default" not in text:
            text += " (default: %(default)s)"
        return text


def _logging_options(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("-v", "--verbose", action="count", default=0, help="log what it does")
    group.add_argument("-q", "--quiet", action="store_true", help="log errors only")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m planning", description=_plain(__doc__.splitlines()[0]))
    sub = p.add_subparsers(dest="command", required=True)
    c = sub.add_parser(
        "check",
        help="recompute the optimal lengths of a MovingAI .scen file",
        formatter_class=_Help,
    )
    _logging_options(c)
    c.add_argument("map", help="MovingAI .map file")
    c.add_argument("scen", help="MovingAI .scen file for that map")
    c.add_argument(
        "--method",
        choices=("field", "astar", "plain"),
        default="field",
        help="batched distance fields, A* (jump points) or plain A* (default: field)",
    )
    c.add_argument("--tol", type=float, default=1e-6, help="allowed error in cells")
    c.add_argument("--show", type=int, default=10, help="mismatching rows to print")
    c.add_argument("--json", action="store_true", help="print one JSON object of the results")
    q = sub.add_parser("path", help="plan one path on a map", formatter_class=_Help)
    _logging_options(q)
    q.add_argument("map", help="MovingAI .map file")
    q.add_argument(
        "--from", dest="start", type=_xy, required=True, metavar="X,Y", help="start cell"
    )
    q.add_argument("--to", dest="goal", type=_xy, required=True, metavar="X,Y", help="goal cell")
    q.add_argument("--planner", choices=("astar", "ompl"), default="astar", help="exact A* or OMPL")
    q.add_argument("--ompl-planner", default="RRTConnect", help="OMPL planner name")
    q.add_argument("--seed", type=int, default=0, help="OMPL's seed")
    q.add_argument(
        "--margin-m", type=float, default=0.2, help="OMPL's clearance from obstacles (m)"
    )
    q.add_argument("--cell-m", type=float, default=1.0, help="cell size in metres")
    q.add_argument("--out", help="write the path to this CSV file")
    return p


class _Progress:
    """Rows done so far on stderr, at most one line every ``every_s`` wall seconds (and the
    last one), unless ``quiet``: a long check is never a silent wait."""

    def __init__(self, quiet: bool, every_s: float = 5.0):
        self.quiet, self.every_s = quiet, every_s
        self.t0 = self.last = time.monotonic()
        self.shown = -1

    def __call__(self, done: int, total: int) -> None:
        now = time.monotonic()
        if self.quiet or done == self.shown or (now - self.last < self.every_s and done < total):
            return
        self.last, self.shown = now, done
        print(f"  {done}/{total} rows checked ({now - self.t0:.0f} s)", file=sys.stderr, flush=True)


def _check(args: argparse.Namespace) -> int:
    grid = read_map(args.map)
    rows = read_scen(args.scen, grid)
    if not args.quiet:
        print(
            f"checking {len(rows)} rows of {args.scen} on a {grid.width} x {grid.height} map "
            f"({args.method}) ...",
            file=sys.stderr,
            flush=True,
        )
    report = check_rows(grid, rows, method=args.method, progress=_Progress(args.quiet))
    bad = report.mismatches(args.tol)
    if args.json:
        shown = [
            {"line": c.row.line, "expected": c.row.optimal_length, "got": c.got}
            for c in bad[: args.show]
        ]
        result = {
            "rows": len(rows),
            "mismatches": len(bad),
            "tolerance_cells": args.tol,
            "max_error": report.max_error,
            "seconds_per_query": report.seconds_per_query,
            "method": args.method,
            "shown": shown,
        }
        print(json.dumps(result, sort_keys=True))
        return 1 if bad else 0
    print(f"rows: {len(rows)}")
    print(f"mismatches: {len(bad)} (tolerance {args.tol:g} cells)")
    for c in bad[: args.show]:
        r = c.row
        print(
            f"  {args.scen}:{r.line}: start x={r.start.col} y={r.start.row} "
            f"goal x={r.goal.col} y={r.goal.row} expected {r.optimal_length:.8f} got {c.got:.8f}"
        )
    print(f"max error: {report.max_error:.3g}")
    print(f"time per query: {report.seconds_per_query * 1e3:.3f} ms ({args.method})")
    return 1 if bad else 0


def _cell_ok(grid: OccupancyGrid, cell: Cell, name: str) -> None:
    where = f"{name} x={cell.col} y={cell.row}"
    if not grid.in_bounds(cell):
        raise MapFormatError(
            grid.source, None, f"{where} is outside the {grid.width}x{grid.height} map"
        )
    if not grid.is_free(cell):
        raise MapFormatError(grid.source, None, f"{where} is a blocked cell")


def _write_csv(path: Path, grid: OccupancyGrid, out: str) -> None:
    with open(out, "w", newline="", encoding="ascii") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "x_m", "y_m"])
        for x_m, y_m in path.waypoints.tolist():
            x, y = x_m / grid.cell_m - 0.5, y_m / grid.cell_m - 0.5
            w.writerow([f"{x:.6g}", f"{y:.6g}", f"{x_m:.6f}", f"{y_m:.6f}"])


def _path(args: argparse.Namespace) -> int:
    grid = read_map(args.map, cell_m=args.cell_m)
    _cell_ok(grid, args.start, "start")
    _cell_ok(grid, args.goal, "goal")
    if args.planner == "astar":
        path = astar(grid, args.start, args.goal)
    else:
        from .ompl_adapter import OmplPlanner  # OMPL loads only when asked for

        planner = OmplPlanner(grid, args.ompl_planner, margin_m=args.margin_m, seed=args.seed)
        path = planner.plan(args.start, args.goal)
    if path is None:
        print(f"no path from {args.start} to {args.goal} ({args.planner})")
        return 1
    print(
        f"length: {path.length_m / grid.cell_m:.8f} cells = {path.length_m:.6f} m, "
        f"{len(path)} waypoints ({args.planner})"
    )
    if args.out:
        _write_csv(path, grid, args.out)
        print(f"wrote {args.out}")
    return 0


def _plain(text: str) -> str:
    return text.replace("``", "")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status."""
    args = _parser().parse_args(argv)
    level = (
        logging.ERROR
        if args.quiet
        else (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    )
    logging.basicConfig(format="%(levelname)s: %(name)s: %(message)s")
    logging.getLogger("planning").setLevel(level)
    try:
        return _check(args) if args.command == "check" else _path(args)
    except (MapFormatError, OSError, ValueError) as exc:
        msg = str(exc) if isinstance(exc, MapFormatError) else _os_message(exc)
        print(f"error: {msg}", file=sys.stderr)
        return 2


def _os_message(exc: Exception) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
