"""MovingAI ``.map`` and ``.scen`` files (https://movingai.com/benchmarks/formats.html).

Map: four header lines ``type octile``, ``height H``, ``width W``, ``map``, then H rows of
exactly W characters. ``.``, ``G`` and ``S`` are passable; ``@``, ``O``, ``T`` and ``W`` are
blocked (the 8-connected benchmark lengths treat swamp as ground and water as blocked); any
other character is an error. A trailing ``\\r`` per line and blank lines after the last row
are tolerated.

Scenario: the header ``version 1`` (any ``version <number>``), then rows of 9 TAB-separated
fields ``bucket map width height start-x start-y goal-x goal-y optimal-length`` where x is the
column and y the row, and width comes before height (the reverse of the map header). The
optimal length is in cells (multiply by ``cell_m`` for metres).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .errors import MapFormatError, excerpt
from .grid import Cell, OccupancyGrid

PASSABLE_CHARS = ".GS"
BLOCKED_CHARS = "@OTW"
_HEADER = ("type", "height", "width", "map")


def read_map(path: str | os.PathLike[str], cell_m: float = 1.0) -> OccupancyGrid:
    """Read a MovingAI ``.map`` file; ``cell_m`` is the side of one cell in metres.

    Raises :class:`MapFormatError` (file and line) on malformed content, ``OSError`` if the
    file cannot be read.
    """
    return parse_map(_read_text(path), source=os.fspath(path), cell_m=cell_m)


MAX_FILE_BYTES = 64 * 2**20  # far above the largest MovingAI benchmark map (about 1 MB)


def _read_text(path: str | os.PathLike[str]) -> str:
    with open(path, encoding="ascii", errors="replace", newline="") as fh:
        text = fh.read(MAX_FILE_BYTES + 1)
    if len(text) > MAX_FILE_BYTES:
        raise MapFormatError(os.fspath(path), None, f"file is larger than {MAX_FILE_BYTES} bytes")
    return text


def _header_int(lines: list[str], i: int, key: str, source: str) -> int:
    if i >= len(lines):
        raise MapFormatError(source, i + 1, f"file ends in the header, expected '{key} <int>'")
    parts = lines[i].split()
    if len(parts) != 2 or parts[0] != key or not parts[1].isdigit() or int(parts[1]) < 1:
        raise MapFormatError(
            source, i + 1, f"expected '{key} <positive integer>', found {excerpt(lines[i])}"
        )
    return int(parts[1])


def parse_map(text: str, source: str = "<string>", cell_m: float = 1.0) -> OccupancyGrid:
    """Parse the text of a MovingAI map (see the module docstring) into a grid."""
    lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
    if not lines[0].startswith("type ") or len(lines[0].split()) != 2:
        raise MapFormatError(source, 1, f"expected 'type octile', found {excerpt(lines[0])}")
    height = _header_int(lines, 1, "height", source)
    width = _header_int(lines, 2, "width", source)
    if len(lines) < 4 or lines[3].strip() != "map":
        found = lines[3] if len(lines) > 3 else "end of file"
        raise MapFormatError(source, 4, f"expected 'map', found {excerpt(found)}")
    while len(lines) > 4 and lines[-1].strip() == "":  # trailing blank lines are harmless
        lines.pop()
    rows = lines[4 : 4 + height]
    if len(rows) < height:
        raise MapFormatError(
            source, 4 + len(rows) + 1, f"expected {height} map rows, found {len(rows)}"
        )
    extra = [i for i, ln in enumerate(lines[4 + height :], start=5 + height) if ln.strip()]
    if extra:
        raise MapFormatError(
            source, extra[0], f"expected {height} map rows (header height), found more"
        )
    known = PASSABLE_CHARS + BLOCKED_CHARS
    known_set = frozenset(known)
    for i, row in enumerate(rows):
        if len(row) != width:
            raise MapFormatError(
                source, 5 + i, f"map row has {len(row)} characters, expected width {width}"
            )
        if not known_set.issuperset(row):
            col = next(j for j, ch in enumerate(row) if ch not in known)
            raise MapFormatError(
                source,
                5 + i,
                f"unknown map character {row[col]!r} at column {col}, expected one of {known!r}",
            )
    return OccupancyGrid.from_strings(rows, PASSABLE_CHARS, cell_m=cell_m, source=source)


def write_map(grid: OccupancyGrid, path: str | os.PathLike[str]) -> None:
    """Write ``grid`` as a MovingAI map: ``.`` for passable, ``@`` for blocked cells."""
    body = "\n".join(grid.to_strings(".", "@"))
    header = f"type octile\nheight {grid.height}\nwidth {grid.width}\nmap\n"
    with open(path, "w", encoding="ascii", newline="\n") as fh:
        fh.write(header + body + "\n")


@dataclass(frozen=True)
class ScenarioRow:
    """One ``.scen`` query. ``optimal_length`` is in cells; ``line`` is the 1-based line."""

    bucket: int
    map_name: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal_length: float
    line: int


_FIELDS = "bucket, map, width, height, start-x, start-y, goal-x, goal-y, optimal-length"


def _parse_scen_row(fields: list[str], source: str, line: int) -> ScenarioRow:
    if len(fields) != 9:
        raise MapFormatError(
            source, line, f"expected 9 tab-separated fields ({_FIELDS}), found {len(fields)}"
        )
    try:
        bucket, width, height, sx, sy, gx, gy = (int(fields[i]) for i in (0, 2, 3, 4, 5, 6, 7))
    except ValueError:
        raise MapFormatError(
            source, line, "expected integers for bucket, width, height and the x/y fields"
        ) from None
    try:
        optimal = float(fields[8])
    except ValueError:
        raise MapFormatError(
            source, line, f"expected a number for optimal-length, found {excerpt(fields[8])}"
        ) from None
    if not np.isfinite(optimal) or optimal < 0:
        raise MapFormatError(
            source, line, f"expected optimal-length >= 0, found {excerpt(fields[8])}"
        )
    return ScenarioRow(bucket, fields[1], width, height, Cell(sy, sx), Cell(gy, gx), optimal, line)


def _check_against_grid(row: ScenarioRow, grid: OccupancyGrid, source: str) -> None:
    if (row.width, row.height) != (grid.width, grid.height):
        raise MapFormatError(
            source,
            row.line,
            f"scenario says width {row.width} height {row.height}, "
            f"expected the map's width {grid.width} height {grid.height}",
        )
    for name, cell in (("start", row.start), ("goal", row.goal)):
        xy = f"x={cell.col} y={cell.row}"
        if not grid.in_bounds(cell):
            raise MapFormatError(
                source, row.line, f"{name} {xy} is outside the {grid.width}x{grid.height} map"
            )
        if not grid.is_free(cell):
            raise MapFormatError(
                source, row.line, f"{name} {xy} is a blocked cell, expected a passable one"
            )


def read_scen(path: str | os.PathLike[str], grid: OccupancyGrid | None = None) -> list[ScenarioRow]:
    """Read a MovingAI ``.scen`` file; with ``grid``, also check every row against the map."""
    source = os.fspath(path)
    lines = _read_text(path).split("\n")
    head = lines[0].strip().split()
    if len(head) != 2 or head[0] != "version":
        raise MapFormatError(source, 1, f"expected 'version 1', found {excerpt(lines[0])}")
    try:
        float(head[1])
    except ValueError:
        raise MapFormatError(
            source, 1, f"expected 'version 1', found {excerpt(lines[0])}"
        ) from None
    rows = []
    for number, text in enumerate(lines[1:], start=2):
        text = text.rstrip("\r")
        if not text.strip():
            continue
        row = _parse_scen_row(text.split("\t"), source, number)
        if grid is not None:
            _check_against_grid(row, grid, source)
        rows.append(row)
    return rows
