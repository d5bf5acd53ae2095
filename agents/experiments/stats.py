"""Statistics of result rows: per-seed means and gaps between allocators with 95% intervals.

A table cell is the mean over evaluation seeds with the half-width of its 95% t interval
(:func:`desim.stats.mean_ci`). A gap between two allocators is a *paired* difference by seed:
every allocator runs on the same evaluation seeds, and a seed fixes the task arrivals, faults
and noise (common random numbers), so the per-seed differences are the natural sample; its CI
is the t interval of their mean. Learned allocators retrained on K training seeds are first
averaged over their training seeds per evaluation seed (the CI then reflects the evaluation
seeds only). Where the two allocators share fewer than two seeds, the gap is Welch's
two-sample difference.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from scipy import stats

from agents.experiments.results import ResultRow, Setting
from desim.stats import mean_ci

__all__ = [
    "Gap",
    "by_allocator",
    "finite",
    "gap_between",
    "hierarchical_gap",
    "of_experiment",
    "per_seed",
    "seed_count",
    "settings_of",
    "signed",
    "unique",
]

T = TypeVar("T")


def unique(values: Iterable[T]) -> list[T]:
    """The distinct values in their first order."""
    out: list[T] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def of_experiment(rows: Sequence[ResultRow], experiment: str) -> list[ResultRow]:
    """The rows of ``experiment``."""
    return [r for r in rows if r.experiment == experiment]


def settings_of(rows: Sequence[ResultRow]) -> list[Setting]:
    """The distinct settings of ``rows``, in their first order."""
    return unique(r.setting for r in rows)


def by_allocator(rows: Sequence[ResultRow]) -> dict[str, list[ResultRow]]:
    """``rows`` grouped by allocator, in their first order."""
    out: dict[str, list[ResultRow]] = {}
    for r in rows:
        out.setdefault(r.allocator, []).append(r)
    return out


def per_seed(rows: Sequence[ResultRow], metric: str) -> dict[int, float]:
    """One value per evaluation seed: the mean over training seeds (finite values only)."""
    sums: dict[int, list[float]] = {}
    for r in rows:
        v = r.value(metric)
        if math.isfinite(v):
            sums.setdefault(r.seed, []).append(v)
    return {s: float(np.mean(vs)) for s, vs in sorted(sums.items())}


def finite(rows: Sequence[ResultRow], metric: str) -> list[float]:
    """The finite values of ``metric`` in ``rows``."""
    return [v for v in (r.value(metric) for r in rows) if math.isfinite(v)]


def seed_count(rows: Sequence[ResultRow]) -> int:
    """How many distinct evaluation seeds the rows hold."""
    return len({r.seed for r in rows})


def signed(value: float, digits: int = 2) -> str:
    """``value`` with its sign and ``digits`` decimals (``n/a`` if not finite)."""
    return "n/a" if not math.isfinite(value) else f"{value:+.{digits}f}"


@dataclass(frozen=True)
class Gap:
    """A difference of means ``a - b`` with the half-width of its 95% CI; ``n`` is the number
    of paired seeds (Welch: the smaller sample)."""

    mean: float
    half: float
    n: int
    method: str  # "paired by seed", "Welch" or "hierarchical bootstrap ..."
    #: an asymmetric interval (a bootstrap's percentiles); ``half`` is then half its width
    bounds: tuple[float, float] | None = None

    @property
    def low(self) -> float:
        """Lower end of the 95% CI."""
        return self.bounds[0] if self.bounds is not None else self.mean - self.half

    @property
    def high(self) -> float:
        """Upper end of the 95% CI."""
        return self.bounds[1] if self.bounds is not None else self.mean + self.half

    @property
    def has_ci(self) -> bool:
        """Whether the gap has a confidence interval (two or more pairs, a finite half-width)."""
        return self.n >= 2 and math.isfinite(self.half)

    def text(self) -> str:
        """'+1.23 [+0.40, +2.06] (paired by seed, n = 10)'."""
        if not math.isfinite(self.half):
            return f"{signed(self.mean)} (no CI, n = {self.n})"
        return (
            f"{signed(self.mean)} [{self.low:+.2f}, {self.high:+.2f}] ({self.method}, n = {self.n})"
        )


def _welch(a: Sequence[float], b: Sequence[float]) -> Gap:
    """Welch's two-sample difference of means, with Welch-Satterthwaite degrees of freedom."""
    ma, mb = float(np.mean(a)), float(np.mean(b))
    if len(a) < 2 or len(b) < 2:
        return Gap(ma - mb, math.nan, min(len(a), len(b)), "Welch")
    va, vb = float(np.var(a, ddof=1)) / len(a), float(np.var(b, ddof=1)) / len(b)
    se = math.sqrt(va + vb)
    if se == 0.0:
        return Gap(ma - mb, 0.0, min(len(a), len(b)), "Welch")
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    return Gap(ma - mb, float(stats.t.ppf(0.975, df) * se), min(len(a), len(b)), "Welch")


def gap_between(
    a_rows: Sequence[ResultRow], b_rows: Sequence[ResultRow], metric: str
) -> Gap | None:
    """``mean(a) - mean(b)`` of ``metric``: paired by seed where two or more seeds are common,
    else Welch; None when either side has no value."""
    a, b = per_seed(a_rows, metric), per_seed(b_rows, metric)
    if not a or not b:
        return None
    common = sorted(set(a) & set(b))
    if len(common) >= 2:
        mean, half = mean_ci([a[s] - b[s] for s in common])
        return Gap(mean, half, len(common), "paired by seed")
    return _welch(list(a.values()), list(b.values()))


def _by_train_seed(rows: Sequence[ResultRow], metric: str) -> dict[int | None, dict[int, float]]:
    out: dict[int | None, dict[int, float]] = {}
    for r in rows:
        v = r.value(metric)
        if math.isfinite(v):
            out.setdefault(r.train_seed, {})[r.seed] = v
    return out


def hierarchical_gap(
    a_rows: Sequence[ResultRow],
    b_rows: Sequence[ResultRow],
    metric: str,
    *,
    reps: int = 10_000,
    seed: int = 0,
) -> Gap | None:
    """``mean(a) - mean(b)`` with a 95% interval that carries the spread of the *training*
    seeds as well as the evaluation seeds' (issue 24): a two-level bootstrap that resamples
    the training seeds (with replacement) and, independently, the evaluation seeds (the design
    is crossed: every network runs on the same evaluation seeds), and takes the 2.5 and 97.5
    percentiles of the resampled mean gaps. When both sides were trained on the same training
    seeds, a's k-th network is paired with b's k-th (the gap per training seed and evaluation
    seed); a side with one network (or a rule) is the same on every draw of training seeds.
    None unless some side has two or more training seeds and two or more evaluation seeds are
    common (then :func:`gap_between` is the interval). Deterministic (``seed``)."""
    ta, tb = _by_train_seed(a_rows, metric), _by_train_seed(b_rows, metric)
    if not ta or not tb or (len(ta) < 2 and len(tb) < 2):
        return None
    evals = sorted(set.intersection(*(set(v) for v in (*ta.values(), *tb.values()))))
    if len(evals) < 2:
        return None
    paired = len(ta) >= 2 and set(ta) == set(tb)
    ka, kb = (
        sorted(ta, key=lambda t: -1 if t is None else t),
        sorted(tb, key=lambda t: -1 if t is None else t),
    )
    a = np.array([[ta[t][s] for s in evals] for t in ka])  # (training seeds, evaluation seeds)
    b = np.array([[tb[t][s] for s in evals] for t in kb])
    rng = np.random.default_rng(seed)
    n = len(evals)
    cols = rng.integers(0, n, size=(reps, n))
    ia = rng.integers(0, len(ka), size=(reps, len(ka)))
    ib = ia if paired else rng.integers(0, len(kb), size=(reps, len(kb)))
    # mean over the drawn networks of each drawn evaluation seed, then over the seeds
    a_mean = a[ia[:, :, None], cols[:, None, :]].mean(axis=(1, 2))
    b_mean = b[ib[:, :, None], cols[:, None, :]].mean(axis=(1, 2))
    draws = a_mean - b_mean
    low, high = (float(v) for v in np.percentile(draws, [2.5, 97.5]))
    mean = float(a.mean() - b.mean())
    method = f"hierarchical bootstrap over {max(len(ka), len(kb))} training x {n} evaluation seeds"
    return Gap(mean, (high - low) / 2, n, method, bounds=(low, high))
