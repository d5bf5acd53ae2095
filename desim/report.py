"""One way of printing results: the rows of a metrics dictionary with labels and units, "n/a"
where a figure is undefined, rendered as a terminal table (rich) or as Markdown.

Every command that prints a run's metrics (``python -m desim.scenario``, the live view's
summary) renders them here, so a figure reads the same everywhere. The rows come from the
metrics dictionary of :mod:`desim.metrics` (and the twin's figures of
:meth:`desim.twin.TwinReport.summary`); this module decides only how they are shown.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from desim.metrics import METRIC_LABELS

__all__ = [
    "NA",
    "TWIN_LABELS",
    "defined",
    "markdown_table",
    "metric_rows",
    "print_table",
    "twin_rows",
]

#: What an undefined figure reads as.
NA = "n/a"

#: The twin's figures (:meth:`desim.twin.TwinReport.summary`) with their units.
TWIN_LABELS: dict[str, str] = {
    "syncs": "syncs received",
    "syncs_lost": "syncs lost",
    "position_err_m_mean": "position error, mean (m)",
    "position_err_m_max": "position error, max (m)",
    "battery_err_wh_mean": "battery error, mean (Wh)",
    "battery_err_wh_max": "battery error, max (Wh)",
    "completion_forecast_err_min": "completion forecast error, mean (min)",
    "completion_forecasts": "completion forecasts checked",
    "speed_estimate_mps": "speed estimate (m/s)",
    "speed_estimate_err_pct": "speed estimate error (%)",
    "energy_estimate_wh_per_m": "energy estimate (Wh/m)",
    "energy_estimate_err_pct": "energy estimate error (%)",
}

# figure -> the count it is a rate or mean over (undefined when that count is 0)
_OVER: dict[str, str] = {
    "completion_pct": "generated",
    "ceiling_pct": "generated",
    "emergent_on_time_pct": "emergent",
    "completion_min": "completed",
    "time_in_system_min": "generated",
}
# twin figure -> the count it is a mean over
_TWIN_OVER: dict[str, str] = {
    "position_err_m_mean": "syncs",
    "position_err_m_max": "syncs",
    "battery_err_wh_mean": "syncs",
    "battery_err_wh_max": "syncs",
    "completion_forecast_err_min": "completion_forecasts",
}


def defined(metrics: Mapping[str, Any], key: str) -> bool:
    """Whether ``metrics[key]`` means something: a finite number whose base is not empty (a
    completion rate over no generated task, a mean wait over no started one is undefined)."""
    value = metrics.get(key)
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return False
    if key == "mean_wait_min":
        started = metrics.get("generated", 1) - metrics.get("never_started", 0)
        return started > 0
    base = _OVER.get(key)
    return base is None or metrics.get(base, 1) != 0


def _text(value: Any, digits: int = 2) -> str:
    if isinstance(value, float):
        return f"{value:.{digits}f}" if math.isfinite(value) else NA
    if value is None:
        return NA
    return str(value)


def metric_rows(metrics: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``(label, value)`` of every headline figure present in ``metrics`` (METRIC_LABELS'
    order), then the mean queue per level; "n/a" for a figure that is undefined."""
    rows = []
    for key, label in METRIC_LABELS.items():
        if key in metrics:
            rows.append((label, _text(metrics[key]) if defined(metrics, key) else NA))
    if "mean_queue" in metrics:
        rows.append(("mean Q_1..Q_K", " / ".join(_text(q) for q in metrics["mean_queue"])))
    return rows


def twin_rows(twin: Mapping[str, Any]) -> list[tuple[str, str]]:
    """``(label, value)`` of the twin's figures, with units; "n/a" for a mean over nothing."""
    rows = []
    for key, value in twin.items():
        base = _TWIN_OVER.get(key)
        undefined = base is not None and twin.get(base, 1) == 0
        rows.append((TWIN_LABELS.get(key, key), NA if undefined else _text(value, 3)))
    return rows


def markdown_table(
    rows: Sequence[tuple[str, str]], head: tuple[str, str] = ("metric", "value")
) -> str:
    """``rows`` as a two-column Markdown table."""
    lines = [f"| {head[0]} | {head[1]} |", "|---|---|"]
    lines += [f"| {a} | {b} |" for a, b in rows]
    return "\n".join(lines)


def print_table(
    rows: Sequence[tuple[str, str]], title: str, head: tuple[str, str] = ("metric", "value")
) -> None:
    """``rows`` as a terminal table on stdout (rich), right-aligned values."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column(head[0])
    table.add_column(head[1], justify="right")
    for a, b in rows:
        table.add_row(a, b)
    Console().print(table)
