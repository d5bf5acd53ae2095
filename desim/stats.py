"""Means with confidence intervals: the one ``mean_ci`` of the project.

Every table of results (``agents.evaluate``, ``tools/eval_table.py``,
``benchmarks/allocators.py``, the experiments' report) takes its cells from :func:`mean_ci`
and prints them with :func:`ci_text`.

One sample has no interval: its half-width is NaN (not 0, which would claim a certainty the
data cannot give) and :func:`ci_text` prints it as ``"12.34 (n = 1)"``, never ``"± 0.00"``.
No sample at all gives NaN for both, printed ``"n/a"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

__all__ = ["ci_text", "mean_ci"]


def mean_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float]:
    """Mean of ``values`` and the half-width of its t-distribution ``level`` interval.

    Two or more values: ``t(0.5 + level / 2, n - 1) * s / sqrt(n)`` (0.0 when all are equal);
    one value: (that value, NaN); none: (NaN, NaN)."""
    arr = np.asarray(values, dtype=float)
    if arr.size == 0:
        return math.nan, math.nan
    if arr.size < 2:
        return float(arr.mean()), math.nan
    half = stats.t.ppf(0.5 + level / 2, arr.size - 1) * arr.std(ddof=1) / math.sqrt(arr.size)
    return float(arr.mean()), float(half)


def ci_text(mean: float, half: float, digits: int = 2, pm: str = "±") -> str:
    """``"mean ± half"``; ``"mean (n = 1)"`` when the half-width is NaN; ``"n/a"`` without a
    mean."""
    if not math.isfinite(mean):
        return "n/a"
    if math.isnan(half):
        return f"{mean:.{digits}f} (n = 1)"
    return f"{mean:.{digits}f} {pm} {half:.{digits}f}"
