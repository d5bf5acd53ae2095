"""results.csv and the paper's numbers: written once, parsed once into typed rows.

The sweep (:mod:`agents.experiments.runner`) gives one dictionary per run;
:func:`write_results_csv` writes them with a fixed column order. Everything downstream (the
statistics, the claims, the rendering) works on :class:`ResultRow` values parsed from that CSV
by :func:`load_results`, so a report can be rebuilt from a CSV alone, and on
:class:`PaperRow` values of the paper's Tables 3-5 (:func:`load_paper`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

from agents.experiments.spec import PAPER_METRICS
from desim.atomic import replacing

__all__ = [
    "HEAD_COLUMNS",
    "TAIL_COLUMNS",
    "PaperRow",
    "ResultRow",
    "Setting",
    "columns_of",
    "load_paper",
    "load_results",
    "parse_results",
    "read_results",
    "write_results_csv",
]

#: the first columns of results.csv; the paper's metrics follow, then every other metric
#: (sorted by name), then the software version and the job key
HEAD_COLUMNS: tuple[str, ...] = (
    "experiment",
    "scenario",
    "horizon_slots",
    "rate",
    "robots",
    "allocator",
    "label",
    "block",
    "paper_method",
    "train_seed",
    "checkpoint",
    "seed",
)
TAIL_COLUMNS: tuple[str, ...] = ("gastwin_version", "key")


# ----------------------------------------------------------------------------- writing
def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def columns_of(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The column order of results.csv for these rows."""
    seen: set[str] = set()
    for row in rows:
        seen.update(row)
    fixed = set(HEAD_COLUMNS) | set(TAIL_COLUMNS)
    paper = [c for c in PAPER_METRICS if c in seen]
    rest = sorted(seen - fixed - set(paper))
    return [*HEAD_COLUMNS, *paper, *rest, *TAIL_COLUMNS]


def write_results_csv(rows: Sequence[Mapping[str, Any]], path: Path) -> None:
    """Write the rows (already in their order) with the columns of :func:`columns_of`."""
    columns = columns_of(rows)
    with replacing(path, newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])


def read_results(path: str | Path) -> list[dict[str, str]]:
    """The raw rows of a results.csv, every value a string (see :func:`load_results`)."""
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


# ----------------------------------------------------------------------------- typed rows
def number(value: Any) -> float:
    """A CSV cell as a float; NaN for an empty or non-numeric cell."""
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _int_or_none(value: Any) -> int | None:
    v = number(value)
    return int(v) if math.isfinite(v) else None


class Setting(NamedTuple):
    """What a scenario was run at: horizon T (slots), task rate chi (1/min), robots M."""

    scenario: str
    horizon_slots: int
    rate: float
    robots: int

    def text(self) -> str:
        """The setting in words for the report."""
        return (
            f"`{self.scenario}`, T = {self.horizon_slots} slots, chi = {self.rate} /min, "
            f"M = {self.robots} robots"
        )


@dataclass(frozen=True)
class ResultRow:
    """One run of one allocator on one setting and evaluation seed; ``metrics`` holds every
    numeric column (NaN where the cell was empty)."""

    experiment: str
    setting: Setting
    allocator: str
    seed: int
    label: str = ""
    block: str = ""
    paper_method: str = ""
    train_seed: int | None = None
    checkpoint: str = ""
    version: str = ""
    key: str = ""
    metrics: Mapping[str, float] = field(default_factory=dict)

    def value(self, metric: str) -> float:
        """The run's ``metric`` (NaN when absent)."""
        return self.metrics.get(metric, math.nan)

    def x(self, name: str) -> int | float:
        """The setting field ``name`` (``rate`` or ``robots``: a figure's x)."""
        value: int | float = getattr(self.setting, name)
        return value

    @property
    def name(self) -> str:
        """The allocator as tables show it: its label, else its registered name."""
        return self.label or self.allocator


_TEXT_COLUMNS = frozenset(HEAD_COLUMNS) | frozenset(TAIL_COLUMNS)


def parse_results(raw: Iterable[Mapping[str, Any]]) -> list[ResultRow]:
    """Typed rows from raw CSV rows (missing text columns are empty)."""
    out = []
    for r in raw:
        horizon, robots = _int_or_none(r.get("horizon_slots")), _int_or_none(r.get("robots"))
        seed = _int_or_none(r.get("seed"))
        out.append(
            ResultRow(
                experiment=str(r.get("experiment") or ""),
                setting=Setting(
                    str(r.get("scenario") or ""),
                    -1 if horizon is None else horizon,
                    number(r.get("rate")),
                    -1 if robots is None else robots,
                ),
                allocator=str(r.get("allocator") or ""),
                seed=-1 if seed is None else seed,
                label=str(r.get("label") or ""),
                block=str(r.get("block") or ""),
                paper_method=str(r.get("paper_method") or ""),
                train_seed=_int_or_none(r.get("train_seed")),
                checkpoint=str(r.get("checkpoint") or ""),
                version=str(r.get("gastwin_version") or ""),
                key=str(r.get("key") or ""),
                metrics={k: number(v) for k, v in r.items() if k not in _TEXT_COLUMNS},
            )
        )
    return out


def load_results(path: str | Path) -> list[ResultRow]:
    """The typed rows of a results.csv."""
    return parse_results(read_results(path))


@dataclass(frozen=True)
class PaperRow:
    """One method's row of the paper's Table 3, 4 or 5 (``horizon``: its T, or "")."""

    table: str
    method: str
    horizon: str
    metrics: Mapping[str, float]

    def value(self, metric: str) -> float:
        """The row's value of ``metric`` (NaN if the paper does not report it)."""
        return self.metrics.get(metric, math.nan)


def load_paper() -> list[PaperRow]:
    """The paper's Tables 3-5 (the copy shipped in ``agents/experiments/data``)."""
    text = (resources.files("agents.experiments") / "data" / "paper_results.csv").read_text(
        encoding="utf-8"
    )
    return [
        PaperRow(
            str(r["table"]),
            str(r["method"]),
            str(r.get("horizon") or ""),
            {m: number(r.get(m)) for m in PAPER_METRICS},
        )
        for r in csv.DictReader(text.splitlines())
    ]
