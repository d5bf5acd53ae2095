"""results.csv, the Markdown tables, the figures, REPORT.md and the claim checker.

Everything here is a function of the result rows (as read back from ``results.csv``: every
value a string), so a report can be rebuilt from a CSV alone, and the claim checker
:func:`check_claims` is a pure function a test can feed a hand-made CSV.

Statistics. A table cell is the mean over runs with the half-width of its 95% t interval
(:func:`agents.evaluate.mean_ci`). A gap between two allocators is a *paired* difference by
seed: every allocator runs on the same evaluation seeds, and a seed fixes the task arrivals,
faults and noise (common random numbers), so the per-seed differences are the natural sample;
its CI is the t interval of their mean. Learned allocators retrained on K training seeds are
first averaged over their training seeds per evaluation seed (the CI then reflects the
evaluation seeds only; the spread over training seeds is reported beside it). Where the two
allocators share fewer than two seeds, the gap is Welch's two-sample difference.

Verdicts on a claim "A above B": *supported* when the whole 95% CI of the gap is above 0,
*not supported* when it is at or below 0 (a CI of [0, 0], no difference at all, counts here),
*inconclusive* when it straddles 0 or cannot be computed (fewer than two runs), *not run* when
the sweep has no rows for it. The paper's numbers come from its own simulator: we compare by
rank and by gap, never by absolute value (docs/MODEL.md section 12).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from agents.evaluate import mean_ci
from agents.experiments.spec import FIGURES, PAPER_BASELINES, PAPER_METRICS
from desim.metrics import METRIC_LABELS

__all__ = [
    "HEAD_COLUMNS",
    "Claim",
    "Gap",
    "check_claims",
    "figure_png",
    "gap_between",
    "load_paper",
    "read_results",
    "report_markdown",
    "table_markdown",
    "write_report",
    "write_results_csv",
]

Row = Mapping[str, Any]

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
SETTING_FIELDS: tuple[str, ...] = ("scenario", "horizon_slots", "rate", "robots")
#: which way is better, for ranks
HIGHER_IS_BETTER: dict[str, bool] = {
    "completion_pct": True,
    "energy_wh": False,
    "mean_wait_min": False,
    "cost": False,
    "distance_m": False,
}
#: experiment -> the paper's table number
PAPER_TABLE: dict[str, str] = {"table3": "3", "table4": "4", "table5": "5"}


# ----------------------------------------------------------------------------- CSV
def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    return str(value)


def columns_of(rows: Sequence[Row]) -> list[str]:
    """The column order of results.csv for these rows."""
    seen: set[str] = set()
    for row in rows:
        seen.update(row)
    fixed = set(HEAD_COLUMNS) | set(TAIL_COLUMNS)
    paper = [c for c in PAPER_METRICS if c in seen]
    rest = sorted(seen - fixed - set(paper))
    return [*HEAD_COLUMNS, *paper, *rest, *TAIL_COLUMNS]


def write_results_csv(rows: Sequence[Row], path: Path) -> None:
    """Write the rows (already in their order) with the columns of :func:`columns_of`."""
    columns = columns_of(rows)
    tmp = Path(f"{path}.tmp")
    with open(tmp, "w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(columns)
        for row in rows:
            writer.writerow([_cell(row.get(c)) for c in columns])
    tmp.replace(path)


def read_results(path: str | Path) -> list[dict[str, str]]:
    """The rows of a results.csv, every value a string."""
    with open(path, encoding="utf-8", newline="") as fh:
        return list(csv.DictReader(fh))


def load_paper() -> list[dict[str, str]]:
    """The paper's Tables 3-5 (the copy shipped in ``agents/experiments/data``)."""
    text = (resources.files("agents.experiments") / "data" / "paper_results.csv").read_text(
        encoding="utf-8"
    )
    return list(csv.DictReader(text.splitlines()))


# ----------------------------------------------------------------------------- grouping
def _num(value: Any) -> float:
    if value is None or value == "":
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _unique(values: Iterable[Any]) -> list[Any]:
    out: list[Any] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def _setting(row: Row) -> tuple[str, ...]:
    return tuple(str(row.get(f, "")) for f in SETTING_FIELDS)


def _of(rows: Sequence[Row], experiment: str) -> list[Row]:
    return [r for r in rows if r.get("experiment") == experiment]


def _settings(rows: Sequence[Row]) -> list[tuple[str, ...]]:
    return _unique(_setting(r) for r in rows)


def _by_allocator(rows: Sequence[Row]) -> dict[str, list[Row]]:
    out: dict[str, list[Row]] = {}
    for r in rows:
        out.setdefault(str(r.get("allocator")), []).append(r)
    return out


def per_seed(rows: Sequence[Row], metric: str) -> dict[int, float]:
    """One value per evaluation seed: the mean over training seeds (finite values only)."""
    sums: dict[int, list[float]] = {}
    for r in rows:
        v = _num(r.get(metric))
        if math.isfinite(v):
            sums.setdefault(int(_num(r.get("seed"))), []).append(v)
    return {s: float(np.mean(vs)) for s, vs in sorted(sums.items())}


def _finite(rows: Sequence[Row], metric: str) -> list[float]:
    return [v for v in (_num(r.get(metric)) for r in rows) if math.isfinite(v)]


def _fmt(mean: float, half: float, digits: int = 2) -> str:
    if not math.isfinite(mean):
        return "n/a"
    if not math.isfinite(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def _signed(value: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:+.{digits}f}"


def _seed_text(rows: Sequence[Row]) -> str:
    seeds = sorted({int(_num(r.get("seed"))) for r in rows if math.isfinite(_num(r.get("seed")))})
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _setting_text(setting: tuple[str, ...]) -> str:
    scenario, horizon, rate, robots = setting
    return f"`{scenario}`, T = {horizon} slots, chi = {rate} /min, M = {robots} robots"


# ----------------------------------------------------------------------------- gaps
@dataclass(frozen=True)
class Gap:
    """A difference of means ``a - b`` with the half-width of its 95% CI."""

    mean: float
    half: float
    n: int
    method: str  # "paired by seed" or "Welch"

    @property
    def low(self) -> float:
        """Lower end of the 95% CI."""
        return self.mean - self.half

    @property
    def high(self) -> float:
        """Upper end of the 95% CI."""
        return self.mean + self.half

    def text(self) -> str:
        """'+1.23 [+0.40, +2.06] (paired by seed, n = 10)'."""
        if not math.isfinite(self.half):
            return f"{_signed(self.mean)} (no CI, n = {self.n})"
        return f"{_signed(self.mean)} [{self.low:+.2f}, {self.high:+.2f}] ({self.method}, n = {self.n})"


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


def gap_between(a_rows: Sequence[Row], b_rows: Sequence[Row], metric: str) -> Gap | None:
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


def verdict_of(gap: Gap | None) -> str:
    """supported / not supported / inconclusive / not run (module docstring)."""
    if gap is None:
        return "not run"
    if gap.n < 2 or not math.isfinite(gap.half):
        return "inconclusive"
    if gap.low > 0:
        return "supported"
    if gap.high <= 0:
        return "not supported"
    return "inconclusive"


# ----------------------------------------------------------------------------- claims
@dataclass(frozen=True)
class Claim:
    """One of the paper's claims, checked on our rows."""

    number: str
    statement: str
    where: str
    paper: str  # the paper's gap, as text
    paper_gap: float | None
    gap: Gap | None  # ours (for the robustness claims: the worst point)
    verdict: str
    details: tuple[str, ...] = ()

    def ours(self) -> str:
        """Our gap as text ('no rows' when the claim was not run)."""
        return "no rows" if self.gap is None else self.gap.text()


def _paper_value(paper: Sequence[Row], table: str, method: str, horizon: str, metric: str) -> float:
    for r in paper:
        if (
            str(r.get("table")) == table
            and r.get("method") == method
            and str(r.get("horizon") or "") == horizon
        ):
            return _num(r.get(metric))
    return math.nan


def _paper_horizons(paper: Sequence[Row], table: str) -> list[str]:
    return sorted(
        {str(r.get("horizon") or "") for r in paper if str(r.get("table")) == table},
        key=lambda h: _num(h) if h else -1.0,
    )


def _paper_horizon_for(
    index: int, setting: tuple[str, ...], count: int, horizons: Sequence[str]
) -> str:
    """The paper's horizon to set beside our ``index``-th of ``count`` settings: the same T if
    the paper has it, else the one at the same position (``--quick``'s shorter horizons), else
    its longest."""
    if not horizons:
        return ""
    if setting[1] in horizons:
        return setting[1]
    if count == len(horizons):
        return horizons[index]
    return horizons[-1]


def _pair_claim(
    number: str,
    statement: str,
    rows: Sequence[Row],
    experiment: str,
    a: str,
    b: str,
    paper: Sequence[Row],
    table: str,
    paper_a: str,
    paper_b: str,
    pick_last: bool,
) -> Claim:
    """'a above b in completion' on one setting of ``experiment`` (its first, or its last:
    the longest horizon)."""
    ours = _of(rows, experiment)
    settings = _settings(ours)
    horizons = _paper_horizons(paper, table)
    paper_h = horizons[-1] if horizons else ""
    pa = _paper_value(paper, table, paper_a, paper_h, "completion_pct")
    pb = _paper_value(paper, table, paper_b, paper_h, "completion_pct")
    paper_gap = pa - pb if math.isfinite(pa) and math.isfinite(pb) else None
    at = f" at T = {paper_h}" if paper_h else ""
    paper_text = (
        f"{_signed(paper_gap)} points ({paper_a} {pa:.2f} vs {paper_b} {pb:.2f}{at})"
        if paper_gap is not None
        else "not in the paper's tables"
    )
    if not settings:
        return Claim(
            number, statement, f"{experiment}: not run", paper_text, paper_gap, None, "not run"
        )
    setting = max(settings, key=lambda s: _num(s[1])) if pick_last else settings[0]
    here = [r for r in ours if _setting(r) == setting]
    groups = _by_allocator(here)
    gap = gap_between(groups.get(a, []), groups.get(b, []), "completion_pct")
    details: list[str] = []
    for name in (a, b):
        vals = _finite(groups.get(name, []), "completion_pct")
        if vals:
            seeds = per_seed(groups[name], "completion_pct")
            m, h = mean_ci(list(seeds.values()))
            runs = f"{len(vals)} runs" + (
                f", CI over the means of {len(seeds)} evaluation seeds"
                if len(seeds) != len(vals)
                else ""
            )
            details.append(f"{name}: completion {_fmt(m, h)} % ({runs})")
        else:
            details.append(f"{name}: no rows")
    spread = _train_seed_spread(groups.get(a, []), groups.get(b, []))
    if spread:
        details.append(spread)
    if gap is not None and paper_gap is not None and math.isfinite(gap.half):
        inside = gap.low <= paper_gap <= gap.high
        details.append(f"the paper's gap {'is' if inside else 'is not'} inside our 95% CI")
    verdict = verdict_of(gap)
    if gap is None:
        missing = [n for n in (a, b) if n not in groups]
        verdict = "not run"
        details.append(f"no rows for {', '.join(missing)}")
    return Claim(
        number,
        statement,
        f"{experiment}, {_setting_text(setting)}",
        paper_text,
        paper_gap,
        gap,
        verdict,
        tuple(details),
    )


def _train_seed_spread(a_rows: Sequence[Row], b_rows: Sequence[Row]) -> str:
    """With retrained allocators: the gap's range over training seeds (a's k-th against b's)."""

    def by_train(rows: Sequence[Row]) -> dict[str, list[Row]]:
        out: dict[str, list[Row]] = {}
        for r in rows:
            out.setdefault(str(r.get("train_seed") or ""), []).append(r)
        return out

    ta, tb = by_train(a_rows), by_train(b_rows)
    if not ta or not tb or (len(ta) < 2 and len(tb) < 2):
        return ""
    means_a = [float(np.mean(_finite(v, "completion_pct"))) for v in ta.values()]
    means_b = [float(np.mean(_finite(v, "completion_pct"))) for v in tb.values()]
    low, high = min(means_a) - max(means_b), max(means_a) - min(means_b)
    return f"over training seeds the gap of means ranges {low:+.2f} to {high:+.2f}"


def _robustness_claim(number: str, rows: Sequence[Row], experiment: str) -> Claim:
    """Claims 3 and 4. At every point x of the figure and against every paper baseline b,
    the paired gap dtppo - b of completion: *not supported* if some gap's CI lies wholly
    below 0 (a baseline significantly above DTPPO somewhere), *supported* if none does (DTPPO
    at least every baseline everywhere, within the CI: a weaker statement than "significantly
    above"), *inconclusive* if some gap has no CI (fewer than two seeds). The claim's gap is
    the worst (lowest mean) one; the details also count the points where DTPPO is
    significantly above, and give the drops from the easiest to the hardest point."""
    fig = FIGURES[experiment]
    statement = (
        f"robust across {fig.x_label}: DTPPO's completion is at least that of every paper "
        f"baseline ({', '.join(PAPER_BASELINES)}) at every point, within the 95% CI (no baseline "
        "significantly above it anywhere)"
    )
    paper_text = f"robustness claimed in the text ({fig.title}); no numbers in the public material"
    ours = _of(rows, experiment)
    points = sorted(_unique(str(r.get(fig.x)) for r in ours), key=_num)
    groups_at = {x: _by_allocator([r for r in ours if str(r.get(fig.x)) == x]) for x in points}
    where = f"{experiment}, {fig.x} = {', '.join(points)}" if points else f"{experiment}: not run"
    have_dtppo = any("dtppo" in g for g in groups_at.values())
    baselines = [b for b in PAPER_BASELINES if any(b in g for g in groups_at.values())]
    if not points or not have_dtppo or not baselines:
        missing = "dtppo" if points and not have_dtppo else "the paper's baselines"
        return Claim(
            number,
            statement,
            where,
            paper_text,
            None,
            None,
            "not run",
            (f"no rows for {missing}",) if points else (),
        )
    worst: tuple[Gap, str, str] | None = None
    above = tied = below = 0
    undecided = False
    for x in points:
        groups = groups_at[x]
        for b in baselines:
            gap = gap_between(groups.get("dtppo", []), groups.get(b, []), "completion_pct")
            if gap is None or gap.n < 2 or not math.isfinite(gap.half):
                undecided = True
                continue
            if gap.low > 0:
                above += 1
            elif gap.high < 0:
                below += 1
            else:
                tied += 1
            if worst is None or gap.mean < worst[0].mean:
                worst = (gap, x, b)
    details = [
        f"DTPPO against {len(baselines)} baselines at {len(points)} points: significantly above "
        f"in {above}, within the CI in {tied}, significantly below in {below}"
    ]
    if worst is not None:
        details.append(f"worst point: {fig.x} = {worst[1]} against {worst[2]}: {worst[0].text()}")
    details.extend(_drops(groups_at, points, fig.easiest, ["dtppo", *baselines], fig.x))
    if below:
        verdict = "not supported"
    elif undecided or worst is None:
        verdict = "inconclusive"
    else:
        verdict = "supported"
    return Claim(
        number,
        statement,
        where,
        paper_text,
        None,
        worst[0] if worst else None,
        verdict,
        tuple(details),
    )


def _drops(
    groups_at: Mapping[str, Mapping[str, Sequence[Row]]],
    points: Sequence[str],
    easiest: str,
    allocators: Sequence[str],
    x: str,
) -> list[str]:
    """Each allocator's completion drop from the easiest point to the hardest (paired by
    seed), and DTPPO's drop against each baseline's."""
    if len(points) < 2:
        return []
    easy, hard = (points[0], points[-1]) if easiest == "min" else (points[-1], points[0])

    def drop_per_seed(name: str) -> dict[int, float]:
        e = per_seed(groups_at[easy].get(name, []), "completion_pct")
        h = per_seed(groups_at[hard].get(name, []), "completion_pct")
        return {s: e[s] - h[s] for s in sorted(set(e) & set(h))}

    out = [
        f"completion drop from the easiest point ({x} = {easy}) to the hardest ({x} = {hard}), "
        "points; and DTPPO's drop minus each baseline's (negative: DTPPO drops less):"
    ]
    drops = {name: drop_per_seed(name) for name in allocators}
    dt = drops.get("dtppo", {})
    for name in allocators:
        d = drops[name]
        if not d:
            out.append(f"  {name}: n/a")
            continue
        m, h = mean_ci(list(d.values()))
        line = f"  {name}: {_fmt(m, h)}"
        if name != "dtppo" and dt:
            common = sorted(set(dt) & set(d))
            if len(common) >= 2:
                dm, dh = mean_ci([dt[s] - d[s] for s in common])
                line += f"; DTPPO's minus this: {_fmt(dm, dh)}"
        out.append(line)
    return out


def check_claims(rows: Sequence[Row], paper: Sequence[Row]) -> list[Claim]:
    """The paper's four claims, checked on result rows (a pure function of its arguments).

    1a. DTPPO above DDQN in completion rate on the gas-station map at the longest horizon
        of table4 (paper: +1.92 points at T = 300); 1b. the same on table3 (paper: +1.94).
    2.  Lyapunov shaping above RL alone: Ly+DTPPO (dtppo) over DTPPO without it
        (dtppo-noly) on table5 (paper: +5.89 points).
    3.  Robustness across task quantity (fig8) and 4. robot count (fig9): see
        :func:`_robustness_claim`; each also reports the drop from the easiest to the hardest
        point, DTPPO's against each baseline's.
    """
    return [
        _pair_claim(
            "1a", "DTPPO above DDQN in completion rate (gas-station map, longest horizon)",
            rows, "table4", "dtppo", "ddqn", paper, "4", "DTPPO", "DDQN", True,
        ),
        _pair_claim(
            "1b", "DTPPO above DDQN in completion rate (MovingAI map)",
            rows, "table3", "dtppo", "ddqn", paper, "3", "DTPPO", "DDQN", False,
        ),
        _pair_claim(
            "2", "Lyapunov shaping above RL alone: Ly+DTPPO above DTPPO without Ly in completion",
            rows, "table5", "dtppo", "dtppo-noly", paper, "5", "Ly+DTPPO", "DTPPO", False,
        ),
        _robustness_claim("3", rows, "fig8"),
        _robustness_claim("4", rows, "fig9"),
    ]  # fmt: skip


# ----------------------------------------------------------------------------- tables
def _metric_header(metric: str) -> str:
    return METRIC_LABELS.get(metric, metric)


def _mean_cell(rows: Sequence[Row], metric: str) -> tuple[float, float, str]:
    """Mean and CI over the evaluation seeds (a retrained allocator's training seeds are
    averaged per evaluation seed first: the runs of one seed share its tasks, so they are
    not independent samples)."""
    vals = _finite(rows, metric)
    if not vals:
        return math.nan, math.nan, "n/a"
    m, h = mean_ci(list(per_seed(rows, metric).values()))
    text = _fmt(m, h)
    if len(vals) < len(rows):
        text += f" (n = {len(vals)})"
    return m, h, text


def _n_text(rows: Sequence[Row]) -> str:
    trains = {str(r.get("train_seed") or "") for r in rows} - {""}
    seeds = {str(r.get("seed")) for r in rows}
    if trains:
        return f"{len(rows)} ({len(trains)}x{len(seeds)})"
    return str(len(rows))


def table_markdown(rows: Sequence[Row], experiment: str, title: str, command: str) -> str:
    """The Markdown table of one experiment: per setting, one row per allocator with the
    paper's five metrics as mean ± 95% CI, and n (runs)."""
    ours = _of(rows, experiment)
    lines = [f"# {title}", ""]
    if not ours:
        return "\n".join([*lines, "No rows.", ""])
    lines += [
        f"Made by `{command}`. Evaluation seeds {_seed_text(ours)}; each cell is the mean over "
        "evaluation seeds ± the half-width of its 95% confidence interval (t distribution; a "
        "retrained allocator's training seeds are averaged per evaluation seed first); n is the number "
        "of runs (learned allocators retrained per setting: training seeds x evaluation seeds). "
        "Every other metric is in `results.csv`.",
        "",
    ]
    for setting in _settings(ours):
        here = [r for r in ours if _setting(r) == setting]
        lines += [f"## {_setting_text(setting)}", ""]
        lines.append(
            "| block | allocator | "
            + " | ".join(_metric_header(m) for m in PAPER_METRICS)
            + " | n |"
        )
        lines.append("|---|---|" + "---:|" * (len(PAPER_METRICS) + 1))
        for _, group in _by_allocator(here).items():
            cells = [_mean_cell(group, m)[2] for m in PAPER_METRICS]
            first = group[0]
            lines.append(
                f"| {first.get('block', '')} | {first.get('label') or first.get('allocator')} | "
                + " | ".join(cells)
                + f" | {_n_text(group)} |"
            )
        lines.append("")
    return "\n".join(lines)


def figure_markdown(rows: Sequence[Row], experiment: str, command: str) -> str:
    """The numbers behind a figure: completion mean ± 95% CI per allocator and point."""
    fig = FIGURES[experiment]
    ours = _of(rows, experiment)
    lines = [f"# {fig.title}: completion rate (%) vs {fig.x_label}", ""]
    if not ours:
        return "\n".join([*lines, "No rows.", ""])
    points = sorted(_unique(str(r.get(fig.x)) for r in ours), key=_num)
    base = _setting(ours[0])
    lines += [
        f"Made by `{command}`. Scenario `{base[0]}`, T = {base[1]} slots; evaluation seeds "
        f"{_seed_text(ours)}; mean ± 95% CI (t distribution). Plot: `{experiment}.png`.",
        "",
        "| allocator | " + " | ".join(f"{fig.x} = {x}" for x in points) + " |",
        "|---|" + "---:|" * len(points),
    ]
    for name, group in _by_allocator(ours).items():
        cells = []
        for x in points:
            at = [r for r in group if str(r.get(fig.x)) == x]
            cells.append(_mean_cell(at, "completion_pct")[2] if at else "")
        lines.append(f"| {group[0].get('label') or name} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def figure_png(rows: Sequence[Row], experiment: str, path: Path) -> bool:
    """Completion rate vs the figure's x, one line per allocator with its 95% band (PNG)."""
    fig_spec = FIGURES[experiment]
    ours = _of(rows, experiment)
    if not ours:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    for name, group in _by_allocator(ours).items():
        xs = sorted(_unique(_num(r.get(fig_spec.x)) for r in group))
        means, halves = [], []
        for x in xs:
            at_x = [r for r in group if _num(r.get(fig_spec.x)) == x]
            vals = list(per_seed(at_x, "completion_pct").values())
            m, h = mean_ci(vals) if vals else (math.nan, math.nan)
            means.append(m)
            halves.append(h)
        mean_arr, half_arr = np.array(means), np.array(halves)
        (line,) = ax.plot(xs, mean_arr, marker="o", label=str(group[0].get("label") or name))
        low = np.clip(mean_arr - half_arr, 0.0, 100.0)  # a rate stays within 0-100 %
        high = np.clip(mean_arr + half_arr, 0.0, 100.0)
        ax.fill_between(xs, low, high, color=line.get_color(), alpha=0.15)
    setting = _setting(ours[0])
    ax.set(
        xlabel=fig_spec.x_label,
        ylabel="completion rate (%)",
        title=f"{fig_spec.title}: {setting[0]}, T = {setting[1]}, "
        f"seeds {_seed_text(ours)} (95% bands, clipped to 0-100)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110, metadata={"Software": None})
    plt.close(fig)
    return True


# ----------------------------------------------------------------------------- REPORT.md
def _order_text(names: Sequence[str], values: Sequence[float], higher: bool) -> str:
    """Best first; equal values joined by '='."""
    pairs = [(n, v) for n, v in zip(names, values, strict=True) if math.isfinite(v)]
    pairs.sort(key=lambda p: -p[1] if higher else p[1])
    if not pairs:
        return "n/a"
    text = pairs[0][0]
    for (_, before), (name, value) in zip(pairs, pairs[1:], strict=False):
        text += (" = " if math.isclose(before, value, rel_tol=1e-9, abs_tol=1e-9) else " > ") + name
    return text


def _kendall(a: Sequence[float], b: Sequence[float]) -> str:
    pairs = [(x, y) for x, y in zip(a, b, strict=True) if math.isfinite(x) and math.isfinite(y)]
    if len(pairs) < 3:
        return "n/a"
    xs, ys = zip(*pairs, strict=True)
    if len(set(xs)) < 2 or len(set(ys)) < 2:
        return "n/a"
    tau = stats.kendalltau(xs, ys).statistic
    return "n/a" if not math.isfinite(tau) else f"{tau:+.2f}"


def _beside_paper(
    rows: Sequence[Row], paper: Sequence[Row], experiment: str, table: str
) -> tuple[list[str], list[str]]:
    """Per setting: the paper's methods, its numbers beside ours, and the rank orders; and one
    line for each setting where our completion order is not the paper's."""
    differ: list[str] = []
    ours = _of(rows, experiment)
    settings = _settings(ours)
    horizons = _paper_horizons(paper, table)
    lines: list[str] = []
    for i, setting in enumerate(settings):
        paper_h = _paper_horizon_for(i, setting, len(settings), horizons)
        here = [r for r in ours if _setting(r) == setting and r.get("paper_method")]
        groups = _by_allocator(here)
        methods = [str(g[0].get("paper_method")) for g in groups.values()]
        note = f" beside the paper's T = {paper_h}" if paper_h and paper_h != setting[1] else ""
        lines += [f"### {_setting_text(setting)}{note}", ""]
        if not groups:
            lines += ["None of the paper's methods was run here.", ""]
            continue
        lines.append(
            "| method (ours) | "
            + " | ".join(f"{_metric_header(m)}: paper | ours" for m in PAPER_METRICS)
            + " |"
        )
        lines.append("|---|" + "---:|---:|" * len(PAPER_METRICS))
        ours_means: dict[str, list[float]] = {m: [] for m in PAPER_METRICS}
        paper_vals: dict[str, list[float]] = {m: [] for m in PAPER_METRICS}
        for method, (name, group) in zip(methods, groups.items(), strict=True):
            cells = []
            for m in PAPER_METRICS:
                pv = _paper_value(paper, table, method, paper_h, m)
                mean, _, text = _mean_cell(group, m)
                ours_means[m].append(mean)
                paper_vals[m].append(pv)
                cells.append(f"{'n/a' if not math.isfinite(pv) else f'{pv:.2f}'} | {text}")
            lines.append(f"| {method} ({name}) | " + " | ".join(cells) + " |")
        lines += [
            "",
            "| metric | paper's order (best first) | our order | Kendall tau |",
            "|---|---|---|---:|",
        ]
        for m in PAPER_METRICS:
            higher = HIGHER_IS_BETTER[m]
            lines.append(
                f"| {_metric_header(m)} ({'higher' if higher else 'lower'} is better) | "
                f"{_order_text(methods, paper_vals[m], higher)} | "
                f"{_order_text(methods, ours_means[m], higher)} | "
                f"{_kendall(paper_vals[m], ours_means[m])} |"
            )
        lines.append("")
        paper_order = _order_text(methods, paper_vals["completion_pct"], True)
        our_order = _order_text(methods, ours_means["completion_pct"], True)
        if paper_order != our_order:
            differ.append(
                f"Table {table}, {_setting_text(setting)}: completion order {our_order} "
                f"(the paper's: {paper_order}; Kendall tau "
                f"{_kendall(paper_vals['completion_pct'], ours_means['completion_pct'])})."
            )
    if table == "5" and lines:
        lines += [
            "The paper's Table 5 gives its waiting times without a unit (425-643, not on the "
            "scale of its Table 4's minutes).",
            "",
        ]
    return lines, differ


def report_markdown(
    rows: Sequence[Row], paper: Sequence[Row], claims: Sequence[Claim], command: str
) -> str:
    """REPORT.md: the claims with verdicts, our numbers beside the paper's, rank orders."""
    experiments = _unique(str(r.get("experiment")) for r in rows)
    versions = sorted({str(r.get("gastwin_version")) for r in rows})
    lines = [
        "# Experiments: our results beside the DTPPO paper's",
        "",
        f"Made by `{command}` (gastwin {', '.join(versions) or '?'}; {len(rows)} result rows in "
        f"`results.csv`; evaluation seeds {_seed_text(rows)}). The paper (Lian et al., JEIT 2025, "
        "doi:10.11999/JEIT241027) ran its own simulator, so methods are compared by rank and "
        "by gap, never by absolute value (docs/MODEL.md section 12). Gaps are paired "
        "differences by seed (all allocators run on the same seeds: common random numbers) "
        "with a 95% t interval, Welch's difference where fewer than two seeds are shared. "
        "Verdicts: *supported* = the whole CI of our gap is above 0; *not supported* = at or "
        "below 0; *inconclusive* = the CI straddles 0 or cannot be computed.",
        "",
        "## Claims",
        "",
        "| # | claim | paper | ours: gap [95% CI] | verdict |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        lines.append(f"| {c.number} | {c.statement} | {c.paper} | {c.ours()} | **{c.verdict}** |")
    lines.append("")
    for c in claims:
        lines += [f"**Claim {c.number}** ({c.where}): {c.verdict}.", ""]
        lines += [f"- {d}" if not d.startswith("  ") else f"    - {d.strip()}" for d in c.details]
        if c.details:
            lines.append("")
    differ = [c for c in claims if c.verdict in ("not supported", "inconclusive")]
    sections: dict[str, tuple[list[str], list[str]]] = {
        e: _beside_paper(rows, paper, e, PAPER_TABLE[e])
        for e in ("table3", "table4", "table5")
        if e in experiments
    }
    lines += ["## Where our results differ from the paper's", ""]
    if differ:
        for c in differ:
            lines.append(
                f"- Claim {c.number} ({c.statement}): the paper reports {c.paper}; our run "
                f"gives {c.ours()}, so it is **{c.verdict}** here."
            )
    else:
        lines.append("- No claim that was run is contradicted or left open by this run.")
    not_run = [c.number for c in claims if c.verdict == "not run"]
    if not_run:
        lines.append(f"- Not run in this sweep: claim(s) {', '.join(not_run)}.")
    for _, rank_lines in sections.values():
        lines += [f"- {line}" for line in rank_lines]
    lines.append(
        "- The order by every metric, per table, is in the sections below (Kendall tau +1: the "
        "paper's order; methods with equal means are joined by '=')."
    )
    lines.append("")
    for experiment, (table_lines, _) in sections.items():
        lines += [
            f"## Table {PAPER_TABLE[experiment]} (`{experiment}.md` has every allocator)",
            "",
            *table_lines,
        ]
    for experiment in ("fig8", "fig9"):
        if experiment not in experiments:
            continue
        fig = FIGURES[experiment]
        lines += [
            f"## {fig.title}: completion rate vs {fig.x_label}",
            "",
            f"![{fig.title}]({experiment}.png)",
            "",
            f"The numbers are in `{experiment}.md`; the paper gives this figure in its text only.",
            "",
        ]
    return "\n".join(lines)


def write_report(
    rows: Sequence[Row],
    out: Path,
    command: str,
    titles: Mapping[str, str],
    paper: Sequence[Row] | None = None,
) -> list[Path]:
    """Write tableN.md, figN.md and figN.png of the experiments in ``rows``, and REPORT.md."""
    out = Path(out)
    paper = load_paper() if paper is None else paper
    written: list[Path] = []
    experiments = _unique(str(r.get("experiment")) for r in rows)
    for experiment in experiments:
        if experiment.startswith("table"):
            path = out / f"{experiment}.md"
            path.write_text(
                table_markdown(rows, experiment, titles.get(experiment, experiment), command),
                encoding="utf-8",
            )
            written.append(path)
        elif experiment in FIGURES:
            md = out / f"{experiment}.md"
            md.write_text(figure_markdown(rows, experiment, command), encoding="utf-8")
            written.append(md)
            png = out / f"{experiment}.png"
            if figure_png(rows, experiment, png):
                written.append(png)
    report = out / "REPORT.md"
    report.write_text(
        report_markdown(rows, paper, check_claims(rows, paper), command), encoding="utf-8"
    )
    written.append(report)
    return written
