"""The experiments' outputs from typed result rows: Markdown tables, figures, REPORT.md.

Every function here is a function of :class:`~agents.experiments.results.ResultRow` values
(parsed once from ``results.csv``), the paper's rows and the checked claims
(:mod:`agents.experiments.claims`); statistics come from :mod:`agents.experiments.stats`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from agents.experiments.claims import (
    DEFAULT_MARGIN,
    MIN_SEEDS,
    Claim,
    check_claims,
    paper_horizon_for,
    paper_horizons,
    paper_value,
)
from agents.experiments.results import PaperRow, ResultRow, load_paper
from agents.experiments.spec import FIGURES, PAPER_METRICS
from agents.experiments.stats import (
    by_allocator,
    finite,
    of_experiment,
    per_seed,
    seed_count,
    settings_of,
    unique,
)
from desim.metrics import METRIC_LABELS
from desim.stats import ci_text, mean_ci

__all__ = [
    "figure_markdown",
    "figure_png",
    "report_markdown",
    "table_markdown",
    "write_report",
]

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


def _metric_header(metric: str) -> str:
    return METRIC_LABELS.get(metric, metric)


def _seed_text(rows: Sequence[ResultRow]) -> str:
    seeds = sorted({r.seed for r in rows if r.seed >= 0})
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


def _few_seeds_note(rows: Sequence[ResultRow]) -> list[str]:
    """A warning line when the intervals rest on fewer than MIN_SEEDS evaluation seeds."""
    n = seed_count(rows)
    if n >= MIN_SEEDS:
        return []
    return [
        f"**Indicative only**: {n} evaluation seed{'s' if n != 1 else ''} (fewer than "
        f"{MIN_SEEDS}); the intervals are too wide to rank anything.",
        "",
    ]


def _mean_cell(rows: Sequence[ResultRow], metric: str) -> tuple[float, float, str]:
    """Mean and CI over the evaluation seeds (a retrained allocator's training seeds are
    averaged per evaluation seed first: the runs of one seed share its tasks, so they are
    not independent samples)."""
    vals = finite(rows, metric)
    if not vals:
        return math.nan, math.nan, "n/a"
    m, h = mean_ci(list(per_seed(rows, metric).values()))
    text = ci_text(m, h)
    if len(vals) < len(rows) and math.isfinite(h):
        text += f" (n = {len(vals)})"
    return m, h, text


def _n_text(rows: Sequence[ResultRow]) -> str:
    trains = {r.train_seed for r in rows} - {None}
    seeds = {r.seed for r in rows}
    if trains:
        return f"{len(rows)} ({len(trains)}x{len(seeds)})"
    return str(len(rows))


# ----------------------------------------------------------------------------- tables
def table_markdown(rows: Sequence[ResultRow], experiment: str, title: str, command: str) -> str:
    """The Markdown table of one experiment: per setting, one row per allocator with the
    paper's five metrics as mean ± 95% CI, and n (runs)."""
    ours = of_experiment(rows, experiment)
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
        *_few_seeds_note(ours),
    ]
    for setting in settings_of(ours):
        here = [r for r in ours if r.setting == setting]
        lines += [f"## {setting.text()}", ""]
        lines.append(
            "| block | allocator | "
            + " | ".join(_metric_header(m) for m in PAPER_METRICS)
            + " | n |"
        )
        lines.append("|---|---|" + "---:|" * (len(PAPER_METRICS) + 1))
        for group in by_allocator(here).values():
            cells = [_mean_cell(group, m)[2] for m in PAPER_METRICS]
            first = group[0]
            lines.append(
                f"| {first.block} | {first.name} | " + " | ".join(cells) + f" | {_n_text(group)} |"
            )
        lines.append("")
    return "\n".join(lines)


def figure_markdown(rows: Sequence[ResultRow], experiment: str, command: str) -> str:
    """The numbers behind a figure: completion mean ± 95% CI per allocator and point."""
    fig = FIGURES[experiment]
    ours = of_experiment(rows, experiment)
    lines = [f"# {fig.title}: completion rate (%) vs {fig.x_label}", ""]
    if not ours:
        return "\n".join([*lines, "No rows.", ""])
    points = sorted(unique(r.x(fig.x) for r in ours))
    base = ours[0].setting
    lines += [
        f"Made by `{command}`. Scenario `{base.scenario}`, T = {base.horizon_slots} slots; "
        f"evaluation seeds {_seed_text(ours)}; mean ± 95% CI (t distribution). Plot: "
        f"`{experiment}.png`.",
        "",
        *_few_seeds_note(ours),
        "| allocator | " + " | ".join(f"{fig.x} = {x}" for x in points) + " |",
        "|---|" + "---:|" * len(points),
    ]
    for group in by_allocator(ours).values():
        cells = []
        for x in points:
            at = [r for r in group if r.x(fig.x) == x]
            cells.append(_mean_cell(at, "completion_pct")[2] if at else "")
        lines.append(f"| {group[0].name} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def figure_png(rows: Sequence[ResultRow], experiment: str, path: Path) -> bool:
    """Completion rate vs the figure's x as small multiples: one panel per allocator with its
    95% band, the reference allocator (``nearest``, the strongest baseline, else the best
    mean) dashed in every other panel, one shared y axis over the range the data use (PNG)."""
    fig_spec = FIGURES[experiment]
    ours = of_experiment(rows, experiment)
    if not ours:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series: dict[str, tuple[list[float], np.ndarray, np.ndarray, np.ndarray]] = {}
    for group in by_allocator(ours).values():
        xs = sorted(unique(float(r.x(fig_spec.x)) for r in group))
        means, halves = [], []
        for x in xs:
            at_x = [r for r in group if r.x(fig_spec.x) == x]
            m, h = mean_ci(list(per_seed(at_x, "completion_pct").values()))
            means.append(m)
            halves.append(h if math.isfinite(h) else 0.0)
        mean_arr, half_arr = np.array(means), np.array(halves)
        low = np.clip(mean_arr - half_arr, 0.0, 100.0)  # a rate stays within 0-100 %
        high = np.clip(mean_arr + half_arr, 0.0, 100.0)
        series[group[0].name] = (xs, mean_arr, low, high)
    reference = (
        "nearest"
        if "nearest" in series
        else max(series, key=lambda k: float(np.nanmean(series[k][1])))
    )
    bottom = float(np.nanmin([v[2].min() for v in series.values()]))
    top = float(np.nanmax([v[3].max() for v in series.values()]))
    bottom, top = max(0.0, math.floor(bottom - 2.0)), min(100.0, math.ceil(top + 1.0))
    if top - bottom < 5.0:
        bottom = max(0.0, top - 5.0)
    ncols = min(4 if len(series) > 9 else 3, len(series))
    nrows = math.ceil(len(series) / ncols)
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(3.3 * ncols, 2.3 * nrows + 1.0), sharex=True, sharey=True,
        squeeze=False,
    )  # fmt: skip
    ref_xs, ref_mean = series[reference][0], series[reference][1]
    for ax, (name, (xs, mean_arr, low, high)) in zip(axes.flat, series.items(), strict=False):
        if name != reference:
            ax.plot(ref_xs, ref_mean, color="0.55", lw=1.2, ls="--")
        ax.fill_between(xs, low, high, color="C0", alpha=0.2, lw=0)
        ax.plot(xs, mean_arr, marker="o", ms=3.5, color="C0")
        ax.set_title(name, fontsize=9, pad=3)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
        ax.set_ylim(bottom, top)
    flat = list(axes.flat)
    for k in range(len(series), len(flat)):
        flat[k].set_visible(False)
        if k - ncols >= 0:  # the panel above a missing one shows the x ticks
            flat[k - ncols].xaxis.set_tick_params(labelbottom=True)
    setting = ours[0].setting
    fig.suptitle(
        f"{fig_spec.title}: {setting.scenario}, T = {setting.horizon_slots}, seeds "
        f"{_seed_text(ours)}\ncompletion rate (%), 95% band; dashed: {reference}",
        fontsize=10,
    )
    fig.supxlabel(fig_spec.x_label, fontsize=9)
    fig.supylabel("completion rate (%)", fontsize=9)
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
    rows: Sequence[ResultRow], paper: Sequence[PaperRow], experiment: str, table: str
) -> tuple[list[str], list[str]]:
    """Per setting: the paper's methods, its numbers beside ours, and the rank orders; and one
    line for each setting where our completion order is not the paper's."""
    differ: list[str] = []
    ours = of_experiment(rows, experiment)
    settings = settings_of(ours)
    horizons = paper_horizons(paper, table)
    lines: list[str] = []
    for i, setting in enumerate(settings):
        paper_h = paper_horizon_for(i, setting, len(settings), horizons)
        groups = by_allocator([r for r in ours if r.setting == setting and r.paper_method])
        methods = [g[0].paper_method for g in groups.values()]
        horizon = str(setting.horizon_slots)
        note = f" beside the paper's T = {paper_h}" if paper_h and paper_h != horizon else ""
        lines += [f"### {setting.text()}{note}", ""]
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
                pv = paper_value(paper, table, method, paper_h, m)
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
                f"Table {table}, {setting.text()}: completion order {our_order} "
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
    rows: Sequence[ResultRow],
    paper: Sequence[PaperRow],
    claims: Sequence[Claim],
    command: str,
    margin: float = DEFAULT_MARGIN,
) -> str:
    """REPORT.md: the claims with verdicts, our numbers beside the paper's, rank orders."""
    experiments = unique(r.experiment for r in rows)
    sections: dict[str, tuple[list[str], list[str]]] = {
        e: _beside_paper(rows, paper, e, PAPER_TABLE[e])
        for e in ("table3", "table4", "table5")
        if e in experiments
    }
    lines = [
        *_report_intro(rows, command, margin),
        *_claims_section(claims),
        *_differences_section(claims, sections),
    ]
    for experiment, (table_lines, _) in sections.items():
        lines += [
            f"## Table {PAPER_TABLE[experiment]} (`{experiment}.md` has every allocator)",
            "",
            *table_lines,
        ]
    for experiment in ("fig8", "fig9"):
        if experiment in experiments:
            lines += _figure_section(experiment)
    return "\n".join(lines)


def _report_intro(rows: Sequence[ResultRow], command: str, margin: float) -> list[str]:
    """REPORT.md's title and how to read its verdicts."""
    versions = sorted({r.version for r in rows})
    return [
        "# Experiments: our results beside the DTPPO paper's",
        "",
        f"Made by `{command}` (gastwin {', '.join(versions) or '?'}; {len(rows)} result rows in "
        f"`results.csv`; evaluation seeds {_seed_text(rows)}). The paper (Lian et al., JEIT 2025, "
        "doi:10.11999/JEIT241027) ran its own simulator, so methods are compared by rank and "
        "by gap, never by absolute value (docs/MODEL.md section 12). Gaps are paired "
        "differences by seed (all allocators run on the same seeds: common random numbers) "
        "with a 95% t interval, Welch's difference where fewer than two seeds are shared. "
        "Verdicts on 'A above B' (claims 1a, 1b, 2): *supported* = the whole CI of our gap is "
        "above 0; *not supported* = at or below 0; *inconclusive* = the CI straddles 0 or "
        "cannot be computed. The robustness claims (3, 4) are non-inferiority claims with a "
        f"margin of {margin:+g} point: *supported* only when the lower end of the CI of every "
        "gap DTPPO - baseline is above the margin; *not supported* when some gap's whole CI is "
        "below it; *inconclusive* otherwise (an interval too wide to show anything supports "
        f"nothing). A verdict resting on fewer than {MIN_SEEDS} evaluation seeds is indicative "
        "only.",
        "",
        *_few_seeds_note(rows),
    ]


def _claims_section(claims: Sequence[Claim]) -> list[str]:
    """The claims' table, then each claim's verdict and details."""
    lines = [
        "## Claims",
        "",
        "| # | claim | paper | ours: gap [95% CI] | verdict |",
        "|---|---|---|---|---|",
    ]
    for c in claims:
        lines.append(
            f"| {c.number} | {c.statement} | {c.paper} | {c.ours()} | **{c.verdict_text()}** |"
        )
    lines.append("")
    for c in claims:
        lines += [f"**Claim {c.number}** ({c.where}): {c.verdict_text()}.", ""]
        lines += [f"- {d}" if not d.startswith("  ") else f"    - {d.strip()}" for d in c.details]
        if c.details:
            lines.append("")
    return lines


def _differences_section(
    claims: Sequence[Claim], sections: Mapping[str, tuple[list[str], list[str]]]
) -> list[str]:
    """Where our results differ from the paper's: the claims not supported or open, what
    was not run, the rank orders."""
    differ = [c for c in claims if c.verdict in ("not supported", "inconclusive")]
    lines = ["## Where our results differ from the paper's", ""]
    if differ:
        for c in differ:
            lines.append(
                f"- Claim {c.number} ({c.statement}): the paper reports {c.paper}; our run "
                f"gives {c.ours()}, so it is **{c.verdict_text()}** here."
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
    return lines


def _figure_section(experiment: str) -> list[str]:
    """A figure's section: its picture and where its numbers are."""
    fig = FIGURES[experiment]
    return [
        f"## {fig.title}: completion rate vs {fig.x_label}",
        "",
        f"![{fig.title}]({experiment}.png)",
        "",
        f"The numbers are in `{experiment}.md`; the paper gives this figure in its text only.",
        "",
    ]


def write_report(
    rows: Sequence[ResultRow],
    out: Path,
    command: str,
    titles: Mapping[str, str],
    paper: Sequence[PaperRow] | None = None,
    margin: float = DEFAULT_MARGIN,
) -> list[Path]:
    """Write tableN.md, figN.md and figN.png of the experiments in ``rows``, and REPORT.md."""
    out = Path(out)
    paper = load_paper() if paper is None else paper
    written: list[Path] = []
    for experiment in unique(r.experiment for r in rows):
        if experiment.startswith("table"):
            path = out / f"{experiment}.md"
            title = titles.get(experiment, experiment)
            path.write_text(table_markdown(rows, experiment, title, command), encoding="utf-8")
            written.append(path)
        elif experiment in FIGURES:
            md = out / f"{experiment}.md"
            md.write_text(figure_markdown(rows, experiment, command), encoding="utf-8")
            written.append(md)
            png = out / f"{experiment}.png"
            if figure_png(rows, experiment, png):
                written.append(png)
    claims = check_claims(rows, paper, margin=margin)
    report = out / "REPORT.md"
    report.write_text(report_markdown(rows, paper, claims, command, margin), encoding="utf-8")
    written.append(report)
    return written
