"""The paper's claims as data (:data:`CLAIMS`), and the checker that weighs our rows against
them (:func:`check_claims`, a pure function of typed rows).

Two kinds of claim:

- *above* ("A above B in completion", claims 1a, 1b, 2): a superiority claim. *Supported* when
  the whole 95% CI of our gap A - B is above 0; *not supported* when it is at or below 0 (a CI
  of [0, 0], no difference at all, counts here); *inconclusive* when it straddles 0 or cannot
  be computed (fewer than two seeds). When a side was retrained on two or more training
  seeds, the interval is a hierarchical bootstrap over training and evaluation seeds
  (:func:`agents.experiments.stats.hierarchical_gap`), so the training seeds' spread is in it;
  the interval over evaluation seeds of seed-averaged runs is kept as a detail.
- *robust* (claims 3 and 4: DTPPO robust across task quantity, robot count): a
  non-inferiority claim against *every allocator the sweep runs* at every point of the figure
  (the paper's baselines and ours, nearest included: a claim is judged against the strongest
  baseline, issue 24), with a stated margin (``margin``, default -1 point of completion).
  *Supported* only when the lower end of the CI of every gap DTPPO - baseline is above the
  margin; *not supported* when some gap's whole CI is below the margin (DTPPO worse by more
  than the margin somewhere); *inconclusive* otherwise: an interval too wide to show anything
  never supports the claim. The details name the strongest other allocator at each point
  with DTPPO's gap to it, and the count the paper's comparison (its baselines only) gives.

*Not run* when the sweep has no rows for the claim. A verdict resting on fewer than
``min_seeds`` (5) evaluation seeds says that it is indicative only. The paper's numbers come
from its own simulator: we compare by rank and by gap, never by absolute value
(docs/MODEL.md section 12).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from agents.experiments.results import PaperRow, ResultRow, Setting
from agents.experiments.spec import FIGURES, PAPER_BASELINES
from agents.experiments.stats import (
    Gap,
    by_allocator,
    finite,
    gap_between,
    hierarchical_gap,
    of_experiment,
    per_seed,
    settings_of,
    signed,
    unique,
)
from desim.stats import ci_text, mean_ci

__all__ = [
    "CLAIMS",
    "DEFAULT_MARGIN",
    "MIN_SEEDS",
    "Claim",
    "ClaimSpec",
    "check_claims",
    "paper_horizon_for",
    "paper_horizons",
    "paper_value",
    "verdict_of",
]

#: the non-inferiority margin of the robustness claims (points of completion)
DEFAULT_MARGIN = -1.0
#: below this many evaluation seeds a verdict is indicative only
MIN_SEEDS = 5


@dataclass(frozen=True)
class ClaimSpec:
    """One claim of the paper, as data.

    ``kind`` "above": our ``a`` above our ``b`` in completion on ``experiment`` (its longest
    horizon if ``longest``, else its first setting), beside the paper's ``paper_a`` and
    ``paper_b`` of its Table ``table``. ``kind`` "robust": ``a`` non-inferior to every paper
    baseline at every point of the figure ``experiment``."""

    number: str
    kind: str  # "above" or "robust"
    experiment: str
    statement: str = ""
    a: str = "dtppo"
    b: str = ""
    table: str = ""
    paper_a: str = ""
    paper_b: str = ""
    longest: bool = False


CLAIMS: tuple[ClaimSpec, ...] = (
    ClaimSpec(
        "1a", "above", "table4",
        "DTPPO above DDQN in completion rate (gas-station map, longest horizon)",
        "dtppo", "ddqn", "4", "DTPPO", "DDQN", longest=True,
    ),
    ClaimSpec(
        "1b", "above", "table3", "DTPPO above DDQN in completion rate (MovingAI map)",
        "dtppo", "ddqn", "3", "DTPPO", "DDQN",
    ),
    ClaimSpec(
        "2", "above", "table5",
        "Lyapunov shaping above RL alone: Ly+DTPPO above DTPPO without Ly in completion",
        "dtppo", "dtppo-noly", "5", "Ly+DTPPO", "DTPPO",
    ),
    ClaimSpec("3", "robust", "fig8"),
    ClaimSpec("4", "robust", "fig9"),
)  # fmt: skip


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims, checked on our rows; ``seeds`` is the fewest evaluation
    seeds any of its gaps rests on."""

    number: str
    statement: str
    where: str
    paper: str  # the paper's gap, as text
    paper_gap: float | None
    gap: Gap | None  # ours (for the robustness claims: the worst point)
    verdict: str
    details: tuple[str, ...] = ()
    seeds: int = 0
    min_seeds: int = MIN_SEEDS

    @property
    def indicative(self) -> bool:
        """A verdict from fewer than ``min_seeds`` evaluation seeds."""
        return self.verdict != "not run" and self.seeds < self.min_seeds

    def verdict_text(self) -> str:
        """The verdict, saying when it is indicative only."""
        if self.indicative:
            return f"{self.verdict} (indicative only: {self.seeds} < {self.min_seeds} seeds)"
        return self.verdict

    def ours(self) -> str:
        """Our gap as text ('no rows' when the claim was not run)."""
        return "no rows" if self.gap is None else self.gap.text()


# ----------------------------------------------------------------------------- the paper
def paper_value(
    paper: Sequence[PaperRow], table: str, method: str, horizon: str, metric: str
) -> float:
    """The paper's ``metric`` for ``method`` at ``horizon`` in ``table`` (NaN if absent)."""
    for r in paper:
        if r.table == table and r.method == method and r.horizon == horizon:
            return r.value(metric)
    return math.nan


def paper_horizons(paper: Sequence[PaperRow], table: str) -> list[str]:
    """The horizons ``table`` of the paper reports, in increasing order."""
    return sorted(
        {r.horizon for r in paper if r.table == table}, key=lambda h: float(h) if h else -1.0
    )


def paper_horizon_for(index: int, setting: Setting, count: int, horizons: Sequence[str]) -> str:
    """The paper's horizon to set beside our ``index``-th of ``count`` settings: the same T if
    the paper has it, else the one at the same position (``--quick``'s shorter horizons), else
    its longest."""
    if not horizons:
        return ""
    if str(setting.horizon_slots) in horizons:
        return str(setting.horizon_slots)
    if count == len(horizons):
        return horizons[index]
    return horizons[-1]


# ----------------------------------------------------------------------------- verdicts
def verdict_of(gap: Gap | None) -> str:
    """The verdict of an "above" claim (module docstring)."""
    if gap is None:
        return "not run"
    if not gap.has_ci:
        return "inconclusive"
    if gap.low > 0:
        return "supported"
    if gap.high <= 0:
        return "not supported"
    return "inconclusive"


def _above_claim(spec: ClaimSpec, rows: Sequence[ResultRow], paper: Sequence[PaperRow]) -> Claim:
    """'a above b in completion' on one setting of the experiment."""
    ours = of_experiment(rows, spec.experiment)
    settings = settings_of(ours)
    horizons = paper_horizons(paper, spec.table)
    paper_h = horizons[-1] if horizons else ""
    pa = paper_value(paper, spec.table, spec.paper_a, paper_h, "completion_pct")
    pb = paper_value(paper, spec.table, spec.paper_b, paper_h, "completion_pct")
    paper_gap = pa - pb if math.isfinite(pa) and math.isfinite(pb) else None
    at = f" at T = {paper_h}" if paper_h else ""
    paper_text = (
        f"{signed(paper_gap)} points ({spec.paper_a} {pa:.2f} vs {spec.paper_b} {pb:.2f}{at})"
        if paper_gap is not None
        else "not in the paper's tables"
    )
    if not settings:
        where = f"{spec.experiment}: not run"
        return Claim(spec.number, spec.statement, where, paper_text, paper_gap, None, "not run")
    setting = max(settings, key=lambda s: s.horizon_slots) if spec.longest else settings[0]
    groups = by_allocator([r for r in ours if r.setting == setting])
    a_rows, b_rows = groups.get(spec.a, []), groups.get(spec.b, [])
    gap = gap_between(a_rows, b_rows, "completion_pct")
    details: list[str] = []
    for name in (spec.a, spec.b):
        vals = finite(groups.get(name, []), "completion_pct")
        if vals:
            seeds = per_seed(groups[name], "completion_pct")
            m, h = mean_ci(list(seeds.values()))
            runs = f"{len(vals)} runs" + (
                f", CI over the means of {len(seeds)} evaluation seeds"
                if len(seeds) != len(vals)
                else ""
            )
            details.append(f"{name}: completion {ci_text(m, h)} % ({runs})")
        else:
            details.append(f"{name}: no rows")
    spread = _train_seed_spread(a_rows, b_rows)
    if spread:
        details.append(spread)
    hier = hierarchical_gap(a_rows, b_rows, "completion_pct")
    if hier is not None and gap is not None:
        # retrained on several training seeds: the verdict rests on an interval that carries
        # their spread, not on one over evaluation seeds of seed-averaged runs
        details.append(f"over evaluation seeds only (training seeds averaged): {gap.text()}")
        trained = max(len({r.train_seed for r in a_rows}), len({r.train_seed for r in b_rows}))
        if trained < MIN_SEEDS:
            details.append(
                f"{trained} training seeds: a bootstrap over so few networks can understate "
                "their spread"
            )
        gap = hier
    if gap is not None and paper_gap is not None and math.isfinite(gap.half):
        inside = gap.low <= paper_gap <= gap.high
        details.append(f"the paper's gap {'is' if inside else 'is not'} inside our 95% CI")
    verdict = verdict_of(gap)
    if gap is None:
        missing = [n for n in (spec.a, spec.b) if n not in groups]
        details.append(f"no rows for {', '.join(missing)}")
    return Claim(
        spec.number,
        spec.statement,
        f"{spec.experiment}, {setting.text()}",
        paper_text,
        paper_gap,
        gap,
        verdict,
        tuple(details),
        seeds=gap.n if gap is not None else 0,
    )


def _train_seed_spread(a_rows: Sequence[ResultRow], b_rows: Sequence[ResultRow]) -> str:
    """With retrained allocators: the gap's range over training seeds (a's k-th against b's)."""

    def by_train(rows: Sequence[ResultRow]) -> dict[int | None, list[ResultRow]]:
        out: dict[int | None, list[ResultRow]] = {}
        for r in rows:
            out.setdefault(r.train_seed, []).append(r)
        return out

    ta, tb = by_train(a_rows), by_train(b_rows)
    if not ta or not tb or (len(ta) < 2 and len(tb) < 2):
        return ""
    means_a = [float(np.mean(finite(v, "completion_pct"))) for v in ta.values()]
    means_b = [float(np.mean(finite(v, "completion_pct"))) for v in tb.values()]
    low, high = min(means_a) - max(means_b), max(means_a) - min(means_b)
    return f"over training seeds the gap of means ranges {low:+.2f} to {high:+.2f}"


@dataclass
class _Tally:
    """The gaps of a robustness claim counted: against the margin (non-inferior, inferior),
    against 0 (above, tied, below), the worst gap (gap, point, baseline), whether some gap had
    no interval, and the fewest seeds any gap rests on."""

    worst: tuple[Gap, int | float, str] | None = None
    above: int = 0
    tied: int = 0
    below: int = 0
    noninferior: int = 0
    inferior: int = 0
    undecided: bool = False
    fewest: float = math.inf


def _tally(
    groups_at: Mapping[int | float, Mapping[str, Sequence[ResultRow]]],
    points: Sequence[int | float],
    a: str,
    baselines: Sequence[str],
    margin: float,
) -> _Tally:
    """Every gap ``a`` - baseline of completion at every point, counted (:class:`_Tally`)."""
    t = _Tally()
    for x in points:
        groups = groups_at[x]
        for b in baselines:
            gap = gap_between(groups.get(a, []), groups.get(b, []), "completion_pct")
            t.fewest = min(t.fewest, gap.n if gap is not None else 0)
            if gap is None or not gap.has_ci:
                t.undecided = True
                continue
            if gap.low > 0:
                t.above += 1
            elif gap.high < 0:
                t.below += 1
            else:
                t.tied += 1
            if gap.low > margin:
                t.noninferior += 1
            elif gap.high < margin:
                t.inferior += 1
            if t.worst is None or gap.mean < t.worst[0].mean:
                t.worst = (gap, x, b)
    return t


def _robustness_claim(spec: ClaimSpec, rows: Sequence[ResultRow], margin: float) -> Claim:
    """Claims 3 and 4: at every point x of the figure and against every other allocator b, the
    paired gap a - b of completion must clear the non-inferiority margin (module docstring).
    The claim's gap is the worst (lowest mean) one; the details count the points where DTPPO
    is non-inferior and where it is significantly above or below, and give the drops from the
    easiest to the hardest point."""
    fig = FIGURES[spec.experiment]
    ours = of_experiment(rows, spec.experiment)
    run = [a for a in unique(r.allocator for r in ours) if a != spec.a]
    statement = (
        f"robust across {fig.x_label}: DTPPO's completion is non-inferior to every allocator "
        f"the sweep runs ({', '.join(run) if run else 'none'}) at every point (the lower end "
        f"of the 95% CI of each gap above the margin of {margin:+g} point)"
    )
    paper_text = f"robustness claimed in the text ({fig.title}); no numbers in the public material"
    points = sorted(unique(r.x(fig.x) for r in ours))
    groups_at = {x: by_allocator([r for r in ours if r.x(fig.x) == x]) for x in points}
    listed = ", ".join(str(x) for x in points)
    where = f"{spec.experiment}, {fig.x} = {listed}" if points else f"{spec.experiment}: not run"
    have_a = any(spec.a in g for g in groups_at.values())
    # judged against the strongest baseline: every allocator the sweep ran here, not only the
    # paper's (issue 24: nearest is above dtppo where the paper's baselines are not)
    baselines = [b for b in run if any(b in g for g in groups_at.values())]
    if not points or not have_a or not baselines:
        missing = spec.a if points and not have_a else "other allocators"
        empty = (f"no rows for {missing}",) if points else ()
        return Claim(spec.number, statement, where, paper_text, None, None, "not run", empty)
    t = _tally(groups_at, points, spec.a, baselines, margin)
    worst, noninferior, inferior = t.worst, t.noninferior, t.inferior
    pairs = len(points) * len(baselines)
    details = [
        f"DTPPO against {len(baselines)} allocators at {len(points)} points: non-inferior "
        f"(CI above {margin:+g}) in {noninferior} of {pairs}, worse by more than the margin in "
        f"{inferior}; significantly above in {t.above}, within the CI in {t.tied}, significantly "
        f"below in {t.below}"
    ]
    if worst is not None:
        details.append(f"worst point: {fig.x} = {worst[1]} against {worst[2]}: {worst[0].text()}")
    details.extend(_strongest(groups_at, points, spec.a, baselines, fig.x))
    paper_only = [b for b in baselines if b in PAPER_BASELINES]
    if paper_only and len(paper_only) < len(baselines):
        details.append(_paper_only(groups_at, points, spec.a, paper_only, margin))
    details.extend(_drops(groups_at, points, fig.easiest, [spec.a, *baselines], fig.x))
    if inferior:
        verdict = "not supported"
    elif t.undecided or worst is None or noninferior < pairs:
        verdict = "inconclusive"
    else:
        verdict = "supported"
    return Claim(
        spec.number,
        statement,
        where,
        paper_text,
        None,
        worst[0] if worst else None,
        verdict,
        tuple(details),
        seeds=0 if not math.isfinite(t.fewest) else int(t.fewest),
    )


def _strongest(
    groups_at: Mapping[int | float, Mapping[str, Sequence[ResultRow]]],
    points: Sequence[int | float],
    a: str,
    baselines: Sequence[str],
    x: str,
) -> list[str]:
    """At each point, the strongest other allocator (highest mean completion) and DTPPO's
    paired gap to it."""
    out = ["the strongest other allocator at each point, and DTPPO's gap to it:"]
    for p in points:
        groups = groups_at[p]
        means = {
            b: float(np.mean(finite(groups[b], "completion_pct")))
            for b in baselines
            if finite(groups.get(b, []), "completion_pct")
        }
        if not means:
            continue
        best = max(means, key=lambda b: (means[b], b))
        gap = gap_between(groups.get(a, []), groups[best], "completion_pct")
        out.append(
            f"  {x} = {p}: {best} ({means[best]:.2f} %); DTPPO - {best}: "
            + (gap.text() if gap is not None else "n/a")
        )
    return out


def _paper_only(
    groups_at: Mapping[int | float, Mapping[str, Sequence[ResultRow]]],
    points: Sequence[int | float],
    a: str,
    baselines: Sequence[str],
    margin: float,
) -> str:
    """The count the paper's comparison would give (its baselines only), for the record."""
    ok = total = 0
    for p in points:
        for b in baselines:
            gap = gap_between(groups_at[p].get(a, []), groups_at[p].get(b, []), "completion_pct")
            if gap is not None and gap.has_ci:
                total += 1
                ok += gap.low > margin
    return (
        f"against the paper's baselines only ({', '.join(baselines)}), as the paper compares: "
        f"non-inferior in {ok} of {total}"
    )


def _drops(
    groups_at: Mapping[int | float, Mapping[str, Sequence[ResultRow]]],
    points: Sequence[int | float],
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
    first = drops.get(allocators[0], {})
    for name in allocators:
        d = drops[name]
        if not d:
            out.append(f"  {name}: n/a")
            continue
        line = f"  {name}: {ci_text(*mean_ci(list(d.values())))}"
        if name != allocators[0] and first:
            common = sorted(set(first) & set(d))
            if len(common) >= 2:
                diff = mean_ci([first[s] - d[s] for s in common])
                line += f"; DTPPO's minus this: {ci_text(*diff)}"
        out.append(line)
    return out


def check_claims(
    rows: Sequence[ResultRow],
    paper: Sequence[PaperRow],
    *,
    margin: float = DEFAULT_MARGIN,
    min_seeds: int = MIN_SEEDS,
    specs: Sequence[ClaimSpec] = CLAIMS,
) -> list[Claim]:
    """The paper's claims (:data:`CLAIMS`), checked on typed result rows (a pure function of
    its arguments). ``margin``: the non-inferiority margin of the robustness claims, in points
    of completion; ``min_seeds``: below it a verdict is indicative only."""
    out = []
    for spec in specs:
        if spec.kind == "above":
            claim = _above_claim(spec, rows, paper)
        elif spec.kind == "robust":
            claim = _robustness_claim(spec, rows, margin)
        else:
            raise ValueError(f"claim {spec.number}: unknown kind '{spec.kind}'")
        out.append(replace(claim, min_seeds=min_seeds))
    return out
