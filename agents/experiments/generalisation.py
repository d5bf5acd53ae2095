"""``python -m agents.experiments generalisation``: the allocators in the conditions of use.

    python -m agents.experiments generalisation                       # the full table, 1 worker
    python -m agents.experiments generalisation --quick               # 2 seeds, T <= 300
    python -m agents.experiments generalisation --checkpoint gen=/tmp/generalist.pt
    python -m agents.experiments generalisation --groups horizon --seeds-for routing=3 --stop-after-min 50

The conditions of issue 24's acceptance (:data:`CONDITIONS`): gas_station_heavy and
pathfinding_heavy at T = 100, 300, 600 and 1440 slots; fleets of M = 2, 4, 8, 12 and 16 robots on
gas_station_heavy with the rate scaled with M (chi = 0.45 M per minute, the heavy regime's 1.8
at M = 4, so the load stays overloaded); three stations no allocator was trained on
(``heldout_yard``, ``heldout_city``, ``heldout_rooms``, the heavy settings of
pathfinding_heavy; desim/data/scenarios). The evaluation seeds (default 94001-94010) are held
out: no training or tuning run used them.

Allocators: nearest, greedy, routing, dtppo (what ``--policy dtppo`` resolves to on the
scenario) and the clairvoyant ``oracle`` (:mod:`agents.oracle`, not an online method), plus
``--allocators`` and ``--checkpoint LABEL=PATH`` (a learned policy from a file). Per
condition the report gives: completion (mean over seeds), the paired 95 % interval of each
allocator against nearest, the share of the oracle's gain over greedy that each captures,
``(x - greedy) / (oracle - greedy)`` on the seeds where the oracle ran ("n/a" when the
oracle's mean gain over greedy is below :data:`MIN_HEADROOM` points), charges per robot-day
(with the ratio to nearest's), and the p95 CPU milliseconds of a decision. First, the
acceptance of issue 24 (:func:`acceptance`), for each learned column (registered learned
allocators and ``--checkpoint`` labels) in each condition: the paired interval against
nearest with its verdict against the group's margin (:data:`MARGINS`: "above",
"non-inferior", "inferior" or "undecided"), the seeds non-inferiority would need at the
observed mean and paired SD (:func:`seeds_needed`), the strongest rule or planner there and
whether it differs from nearest, the charges per robot-day against nearest's (within
:data:`CHARGE_RATIO` at T = 1440), and a count ("non-inferior in X of Y, above in Z of Y").

Every run is one job, cached as ``<out>/cache/<key>.json``. The key: the resolved scenario
(the station file's sha256 in place of its name), the allocator (a learned one by its
checkpoint file's sha256 alone: ``dtppo`` and a ``--checkpoint`` column that load the same file
are one run), its parameters, the seed and the gastwin package version, not the code; a
record lists the sha256 of every project module its run loaded and is reused only while all
of them are unchanged (:class:`agents.experiments.keys.SourceCheck`), so a commit to code no
run loaded keeps the cache. A stopped run resumes where it stopped and the report can be
rewritten from the cache alone (``--report-only``). Progress goes to stderr and one line a
finished job to ``<out>/progress.log``. Jobs run the cheap allocators first, routing and the
look-aheads next, the oracle last, each seed over every condition before the next seed, so
``--stop-after-min`` (start no job after that many minutes, then write the report from what
is done; each cell says on how many seeds) leaves the same seeds in every condition.
``--seeds-for ALLOC=N`` runs a column on the first N seeds only (the oracle's default is 3:
it costs minutes a run; ``--oracle-seeds N`` is ``--seeds-for oracle=N``).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import shlex
import statistics
import sys
import time
from collections.abc import Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from agents.evaluate import parse_seeds
from agents.experiments.cache import Cache
from agents.experiments.executors import _init_worker
from agents.experiments.keys import (
    SourceCheck,
    canonical_json,
    file_sha256,
    package_version,
    scenario_identity,
    sha256_text,
)
from desim.atomic import replacing
from desim.scenario import Scenario, load_scenario, with_run_options
from desim.stats import mean_ci

__all__ = ["CONDITIONS", "Condition", "build_parser", "main", "plan", "render"]

DEFAULT_SEEDS = "94001-94010"
QUICK_SEEDS = "94001-94002"
#: the oracle runs on the first 3 evaluation seeds by default (it costs minutes a run)
DEFAULT_ORACLE_SEEDS = 3
DEFAULT_ALLOCATORS: tuple[str, ...] = ("nearest", "greedy", "routing", "dtppo", "oracle")
#: the oracle's mean gain over greedy below which a share is "n/a" (points)
MIN_HEADROOM = 0.5
#: allocators whose decision latency is reported (the planners' and the oracle's are not the
#: point: the oracle is not online)
GROUPS = ("horizon", "fleet", "station")


@dataclass(frozen=True)
class Condition:
    """One condition: a scenario with the overrides that make it."""

    group: str
    label: str
    scenario: str
    horizon_slots: int | None = None
    robots: int | None = None
    rate: float | None = None

    def resolve(self) -> Scenario:
        """The scenario this condition runs: its base with the condition's run options."""
        return with_run_options(
            load_scenario(self.scenario),
            horizon_slots=self.horizon_slots,
            robots=self.robots,
            rate=self.rate,
        )


def _conditions() -> tuple[Condition, ...]:
    out: list[Condition] = []
    for scenario in ("gas_station_heavy", "pathfinding_heavy"):
        for t in (100, 300, 600, 1440):
            out.append(Condition("horizon", f"{scenario} T={t}", scenario, horizon_slots=t))
    for m in (2, 4, 8, 12, 16):
        out.append(
            Condition(
                "fleet",
                f"gas_station_heavy M={m} chi={0.45 * m:g}",
                "gas_station_heavy",
                horizon_slots=300,
                robots=m,
                rate=round(0.45 * m, 6),
            )
        )
    for name in ("heldout_yard", "heldout_city", "heldout_rooms"):
        out.append(Condition("station", f"{name} T=300", name, horizon_slots=300))
    return tuple(out)


CONDITIONS: tuple[Condition, ...] = _conditions()


class UsageError(ValueError):
    """Bad command-line input (exit status 2)."""


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser of this command."""
    from desim.options import CommandParser

    p = CommandParser(
        prog="python -m agents.experiments generalisation", description=__doc__.splitlines()[0]
    )
    p.add_argument("--seeds", default=None, help=f"evaluation seeds (default {DEFAULT_SEEDS})")
    p.add_argument("--quick", action="store_true", help=f"seeds {QUICK_SEEDS}, T <= 300, M <= 8")
    p.add_argument("--groups", default=",".join(GROUPS), help="comma-separated condition groups")
    p.add_argument(
        "--conditions", default=None, help="comma-separated condition labels (default: all)"
    )
    p.add_argument(
        "--allocators",
        default=",".join(DEFAULT_ALLOCATORS),
        help="comma-separated registered allocators",
    )
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="LABEL=PATH",
        help="a learned policy from a checkpoint file, shown as LABEL (repeatable)",
    )
    p.add_argument(
        "--seeds-for",
        action="append",
        default=[],
        metavar="ALLOC=N",
        help="run allocator (or --checkpoint label) ALLOC on the first N seeds only "
        f"(repeatable; the oracle's default is {DEFAULT_ORACLE_SEEDS}: its cost)",
    )
    p.add_argument(
        "--oracle-seeds",
        type=int,
        default=None,
        help="the same as --seeds-for oracle=N",
    )
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--out", default="runs/generalisation", help="cache folder parent")
    p.add_argument(
        "--report", default="docs/results/generalisation.md", help="the Markdown report to write"
    )
    p.add_argument("--report-only", action="store_true", help="run nothing: report the cache")
    p.add_argument(
        "--stop-after-min", type=float, default=None, help="start no job after this many minutes"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


@dataclass(frozen=True)
class Job:
    condition: Condition
    allocator: str  # the column label
    seed: int
    key: str
    payload: dict[str, Any]


def _checkpoints(items: Sequence[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for item in items:
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            raise UsageError(f"--checkpoint: '{item}' is not LABEL=PATH")
        if not Path(path).is_file():
            raise UsageError(f"--checkpoint: {path}: no such file")
        out[label] = Path(path)
    return out


def _resolved_checkpoint(allocator: str, scenario: Scenario) -> tuple[str | None, str]:
    """A learned registered allocator's checkpoint on ``scenario``: (the file it loads, its
    sha256) for a learned allocator, the file being the one ``--policy`` loads (the
    scenario's own if it fits, else the generalist: :func:`agents.shipped.load_shipped`);
    (None, its base's sha256) for a look-ahead over a learned base; (None, '') for a rule;
    (None, '(none: why)') when no shipped file fits (the cell's failure)."""
    from agents.experiments.spec import LEARNED

    if allocator not in LEARNED and not allocator.endswith("-lookahead"):
        return None, ""
    try:
        if allocator in LEARNED:
            from agents.experiments.runner import _shipped

            path = _shipped(allocator, scenario)
            return str(path), file_sha256(path)
        from agents.shipped import shipped_checkpoint

        return None, file_sha256(
            shipped_checkpoint(allocator.removesuffix("-lookahead"), scenario.name)
        )
    except Exception as err:  # noqa: BLE001 - reported as the cell's failure
        return None, f"(none: {err})"


#: the order of the job tiers: the cheap allocators first, the planners, the oracle last
def _tier(label: str) -> int:
    if label == "oracle":
        return 2
    return 1 if label == "routing" or label.endswith("-lookahead") else 0


def plan(
    conditions: Sequence[Condition],
    allocators: Sequence[str],
    checkpoints: dict[str, Path],
    seeds: Sequence[int],
    seeds_for: dict[str, int] | None = None,
) -> list[Job]:
    """Every job, in the order they are run: the cheap allocators first, then routing and
    the look-aheads, then the oracle; within each, seed by seed over every condition (so a
    stopped run has the same seeds in every condition), the conditions of fewer robot-slots
    first (so a stopped oracle leaves out the costliest). ``seeds_for``: a column's count of
    seeds (the first N of ``seeds``; every seed when absent).

    The key of a job: the resolved scenario (:func:`scenario_identity`, the station file's
    sha256 included), the allocator (a learned one by its checkpoint file's sha256 alone, so
    a registered learned allocator and a ``--checkpoint`` column that load the same file are
    one run), its registry parameters, the seed and the gastwin *package* version; not the
    code: a record lists the sha256 of every module source its run loaded and is used only
    while they are all unchanged (:class:`agents.experiments.keys.SourceCheck`)."""
    from agents.experiments.runner import _allocator_params

    software = package_version()
    seeds_for = seeds_for or {}
    jobs: list[tuple[tuple[int, ...], Job]] = []
    columns: list[tuple[str, str | None, str | None]] = [(a, None, None) for a in allocators]
    columns += [(label, str(path), file_sha256(path)) for label, path in checkpoints.items()]
    for c_index, cond in enumerate(conditions):
        scenario = cond.resolve()
        identity = scenario_identity(scenario)
        scenario_json = canonical_json(scenario.model_dump(mode="json"))
        cost = scenario.horizon.horizon_slots * scenario.robots.count  # the cheap first
        for col_index, (label, given, given_sha) in enumerate(columns):
            path, sha = (
                (given, given_sha) if given is not None else _resolved_checkpoint(label, scenario)
            )
            learned = path is not None
            params = {} if learned else _allocator_params(label)
            chosen = seeds[: seeds_for[label]] if label in seeds_for else seeds
            for s_index, seed in enumerate(chosen):
                job_id: dict[str, Any] = {
                    "job": "eval-timed",
                    **identity,
                    "allocator": "(checkpoint)" if learned else label,
                    "checkpoint_sha256": sha or None,
                    "seed": seed,
                    "gastwin": software,
                }
                if params:
                    job_id["policy_params"] = params
                key = sha256_text(canonical_json(job_id))
                payload = {
                    "key": key,
                    "scenario": scenario_json,
                    "allocator": label,
                    "checkpoint": path,
                    "seed": seed,
                }
                order = (_tier(label), s_index, cost, c_index, col_index)
                jobs.append((order, Job(cond, label, seed, key, payload)))
    jobs.sort(key=lambda item: item[0])
    return [job for _, job in jobs]


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total, desc="generalisation", unit="run", file=sys.stderr, disable=not enabled
    )


def run(
    jobs: Sequence[Job],
    cache: Cache,
    workers: int,
    *,
    stop_after_s: float | None = None,
    progress: bool = True,
    log: Path | None = None,
) -> tuple[int, int]:
    """Run the jobs not in the cache (at most ``workers`` at a time); (computed, cached).
    ``log``: a file that gets one line per finished job (time, count, job, CPU seconds)."""
    from agents.experiments.timed import run_timed

    todo: list[Job] = []
    seen: set[str] = set()
    for j in jobs:  # a condition may repeat another (M = 4 is T = 300): one run per key
        if j.key not in seen and cache.get(j.key) is None:
            todo.append(j)
        seen.add(j.key)
    cached = len(seen) - len(todo)
    start = time.monotonic()
    bar = _progress(len(todo), progress)
    computed = 0
    with ProcessPoolExecutor(
        max_workers=max(1, workers),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_init_worker,
    ) as pool:
        pending: dict[Future[str], Job] = {}
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < max(1, workers):
                if stop_after_s is not None and time.monotonic() - start > stop_after_s:
                    queue.clear()
                    break
                job = queue.pop(0)
                pending[pool.submit(run_timed, job.payload)] = job
                bar.set_postfix_str(f"{job.condition.label} {job.allocator} {job.seed}")
            if not pending:
                break
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                job = pending.pop(future)
                record = json.loads(future.result())
                cache.put(job.key, record)
                computed += 1
                bar.update(1)
                if log is not None:
                    _log_line(log, computed, len(todo), job, record)
    bar.close()
    return computed, cached


def _log_line(log: Path, done: int, total: int, job: Job, record: dict[str, Any]) -> None:
    cpu = record.get("timing", {}).get("run_cpu_s")
    result = (
        f"error {record['error']}"
        if "error" in record
        else f"completion {record['metrics'].get('completion_pct', math.nan):.2f}"
    )
    stamp = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a", encoding="utf-8") as fh:
        fh.write(
            f"{stamp} UTC {done}/{total} {job.condition.label} | {job.allocator} | {job.seed}"
            f" | {result} | cpu {cpu if cpu is None else round(cpu, 1)} s\n"
        )


# ----------------------------------------------------------------------------- the report
def _records(jobs: Sequence[Job], cache: Cache) -> dict[tuple[str, str], dict[int, dict]]:
    """(condition label, allocator) -> seed -> cached record (missing jobs left out)."""
    out: dict[tuple[str, str], dict[int, dict]] = {}
    for job in jobs:
        record = cache.get(job.key)
        if record is not None:
            out.setdefault((job.condition.label, job.allocator), {})[job.seed] = record
    return out


def _done(jobs: Sequence[Job], cache: Cache) -> int:
    return sum(1 for key in {j.key for j in jobs} if cache.get(key) is not None)


def _all(recs: dict[tuple[str, str], dict[int, dict]]) -> list[dict]:
    return [r for by_seed in recs.values() for r in by_seed.values()]


def _metric(records: dict[int, dict], name: str) -> dict[int, float]:
    return {s: float(r["metrics"][name]) for s, r in records.items() if "error" not in r}


def _failure(records: dict[int, dict]) -> str | None:
    for r in records.values():
        if "error" in r:
            return str(r["error"])
    return None


def _fmt(value: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def _gap(a: dict[int, float], b: dict[int, float]) -> str:
    common = sorted(set(a) & set(b))
    if not common:
        return "—"
    diffs = [a[s] - b[s] for s in common]
    mean, half = mean_ci(diffs)
    if len(common) < 2 or not math.isfinite(half):
        return f"{mean:+.2f} (n = {len(common)})"
    return f"{mean:+.2f} [{mean - half:+.2f}, {mean + half:+.2f}]" + (
        "" if len(common) >= 10 else f" (n = {len(common)})"
    )


def share(x: float, greedy: float, oracle: float) -> float:
    """The share of the oracle's gain over greedy that ``x`` captures; nan when the gain is
    below :data:`MIN_HEADROOM` points."""
    if not (math.isfinite(oracle) and math.isfinite(greedy)) or oracle - greedy < MIN_HEADROOM:
        return math.nan
    return (x - greedy) / (oracle - greedy)


def _mean_on(values: dict[int, float], seeds: Sequence[int]) -> float:
    chosen = [values[s] for s in seeds if s in values]
    return sum(chosen) / len(chosen) if chosen and len(chosen) == len(seeds) else math.nan


# ----------------------------------------------------------------------------- acceptance
#: the non-inferiority margin against nearest of each group (points; issue 24's acceptance)
MARGINS: dict[str, float] = {"horizon": -0.5, "fleet": -0.5, "station": -1.0}
#: charges per robot-day at most this ratio to nearest's at T = 1440 (issue 24)
CHARGE_RATIO = 1.2
#: the horizon of the charges check (slots of one minute: 24 h)
CHARGE_HORIZON = 1440
#: seed counts above this are "not reachable" in practice (the search stops there)
MAX_SEEDS = 100_000


@dataclass(frozen=True)
class Paired:
    """The paired difference ``a - b`` over their common seeds: n, mean, SD, 95 % t bounds
    (NaN bounds and SD with fewer than two seeds)."""

    n: int
    mean: float
    sd: float
    lo: float
    hi: float


def paired(a: dict[int, float], b: dict[int, float]) -> Paired:
    """:class:`Paired` of ``a - b`` on the seeds both have."""
    common = sorted(set(a) & set(b))
    diffs = [a[s] - b[s] for s in common]
    mean, half = mean_ci(diffs)
    sd = statistics.stdev(diffs) if len(diffs) >= 2 else math.nan
    return Paired(len(diffs), mean, sd, mean - half, mean + half)


def verdict(gap: Paired, margin: float) -> str:
    """ "above" (lower bound above 0), "non-inferior" (lower bound above ``margin``),
    "inferior" (upper bound below ``margin``), else "undecided" (also with < 2 seeds)."""
    if gap.n < 2 or not math.isfinite(gap.lo):
        return "undecided"
    if gap.lo > 0:
        return "above"
    if gap.lo > margin:
        return "non-inferior"
    if gap.hi < margin:
        return "inferior"
    return "undecided"


def seeds_needed(mean: float, sd: float, margin: float) -> int | None:
    """The fewest paired seeds at which a 95 % t interval with this ``mean`` and paired
    ``sd`` has its lower bound above ``margin`` (so about even odds of showing
    non-inferiority if the observed mean is the true one); None when ``mean`` is not above
    the margin (not reachable) or more than :data:`MAX_SEEDS` would be needed."""
    from scipy import stats

    if not (math.isfinite(mean) and mean > margin):
        return None
    if not math.isfinite(sd) or sd <= 0:
        return 2
    gap = mean - margin

    # lower bound mean - t(0.975, n - 1) sd / sqrt(n) > margin; search doubling, then bisect
    def ok(n: int) -> bool:
        return bool(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n) < gap)

    hi = 2
    while not ok(hi):
        hi *= 2
        if hi > MAX_SEEDS:
            return None
    lo = max(2, hi // 2)
    if ok(lo):
        return lo
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def learned_columns(columns: Sequence[str]) -> list[str]:
    """The learned columns: registered learned allocators and ``--checkpoint`` labels (every
    column that is not a registered allocator)."""
    import agents.registry  # noqa: F401 - registers every allocator of agents
    from agents.experiments.spec import LEARNED
    from desim.policy import available_policies

    known = available_policies()
    return [c for c in columns if c in LEARNED or c not in known]


def _strongest(cond: Condition, columns: Sequence[str], learned: Sequence[str], comp: Any) -> str:
    """The rule or planner (not learned, not the oracle) that is highest here, judged by its
    mean paired difference against nearest on the seeds both ran (nearest's own is 0: a
    column with fewer seeds is not judged by an easier subset's mean), with that interval."""
    near = comp(cond, "nearest")
    gaps: dict[str, Paired] = {}
    for col in columns:
        if col in learned or col in ("oracle", "nearest"):
            continue
        gap = paired(comp(cond, col), near)
        if gap.n:
            gaps[col] = gap
    best = max(gaps, key=lambda c: gaps[c].mean, default=None)
    if best is None or gaps[best].mean <= 0:
        return f"nearest ({sum(near.values()) / len(near):.2f})" if near else "—"
    gap = gaps[best]
    if gap.n >= 2 and math.isfinite(gap.lo):
        sig = "above nearest" if gap.lo > 0 else "n.s."
        return f"{best} ({gap.mean:+.2f} [{gap.lo:+.2f}, {gap.hi:+.2f}] vs nearest, n = {gap.n}: {sig})"
    return f"{best} ({gap.mean:+.2f} vs nearest, n = {gap.n}: not tested)"


def _charges_per_day(cond: Condition, records: dict[int, dict]) -> dict[int, float]:
    scenario = cond.resolve()
    days = scenario.robots.count * scenario.horizon.horizon_s / 86400.0
    return {s: v / days for s, v in _metric(records, "charges").items()}


def acceptance(
    conditions: Sequence[Condition],
    columns: Sequence[str],
    recs: dict[tuple[str, str], dict[int, dict]],
) -> list[str]:
    """The acceptance section of issue 24 for every learned column (Markdown lines)."""
    learned = learned_columns(columns)

    def comp(cond: Condition, col: str) -> dict[int, float]:
        return _metric(recs.get((cond.label, col), {}), "completion_pct")

    lines = [
        "## Acceptance (issue 24): each learned column against nearest",
        "",
        "Paired 95 % t interval of completion (points) against nearest over the seeds both ran;",
        "**above**: lower bound above 0; **non-inferior**: lower bound above the margin (-0.5",
        "points for the horizon and fleet groups, -1 for the held-out stations); **inferior**:",
        "upper bound below the margin; else **undecided**. *Seeds needed*: the paired seeds at",
        "which the interval's lower bound would clear the margin if the observed mean and paired",
        'SD held (about even odds of showing it; "not reachable" when the mean is not above',
        "the margin). *Strongest rule*: of the rules and planners run there (not learned, not",
        "the oracle), the one most above nearest in mean paired difference on the seeds both",
        "ran (nearest itself when none is above it), with that interval. *Charges*:",
        "charges per robot-day as a ratio to nearest's; at T = 1440 the issue's check, within",
        f"{CHARGE_RATIO - 1:.0%} of nearest's unless the completion gain pays for more (shown as",
        "the gain's interval).",
        "",
    ]
    summary: list[str] = []
    for col in learned:
        lines += [
            f"### {col}",
            "",
            "| condition | margin | n | mean - nearest [95 % CI] | paired SD | verdict | "
            "seeds needed | strongest rule | charges / robot-day vs nearest |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        counts: dict[str, list[int]] = {}
        for cond in conditions:
            margin = MARGINS.get(cond.group, -0.5)
            recs_col = recs.get((cond.label, col), {})
            fail = _failure(recs_col)
            near = comp(cond, "nearest")
            gap = paired(comp(cond, col), near)
            tally = counts.setdefault(cond.group, [0, 0, 0])
            tally[2] += 1
            if fail or gap.n == 0:
                why = f"fails: {fail}" if fail else "not run"
                lines.append(
                    f"| {cond.label} | {margin:+g} | 0 | — | — | {why} | — | "
                    f"{_strongest(cond, columns, learned, comp)} | — |"
                )
                continue
            v = verdict(gap, margin)
            tally[0] += v in ("non-inferior", "above")
            tally[1] += v == "above"
            ci = (
                f"{gap.mean:+.2f} [{gap.lo:+.2f}, {gap.hi:+.2f}]"
                if math.isfinite(gap.lo)
                else f"{gap.mean:+.2f}"
            )
            if v in ("non-inferior", "above"):
                need = "(shown)"
            else:
                n_need = seeds_needed(gap.mean, gap.sd, margin)
                need = "not reachable" if n_need is None else str(n_need)
            mine_c = _charges_per_day(cond, recs_col)
            near_c = _charges_per_day(cond, recs.get((cond.label, "nearest"), {}))
            charges = "—"
            if mine_c and near_c:
                m = sum(mine_c.values()) / len(mine_c)
                nc = sum(near_c.values()) / len(near_c)
                ratio = m / nc if nc > 0 else math.nan
                charges = f"{m:.1f} / {nc:.1f} = {_fmt(ratio)}"
                if cond.horizon_slots == CHARGE_HORIZON:
                    if math.isfinite(ratio) and ratio <= CHARGE_RATIO:
                        charges += f" (within {CHARGE_RATIO - 1:.0%}: yes)"
                    else:
                        charges += f" (within {CHARGE_RATIO - 1:.0%}: no; gain {ci})"
            lines.append(
                f"| {cond.label} | {margin:+g} | {gap.n} | {ci} | {_fmt(gap.sd)} | {v} | "
                f"{need} | {_strongest(cond, columns, learned, comp)} | {charges} |"
            )
        total = [sum(t[i] for t in counts.values()) for i in range(3)]
        groups = "; ".join(
            f"{g}: non-inferior {t[0]} of {t[2]}, above {t[1]} of {t[2]}" for g, t in counts.items()
        )
        line = (
            f"**{col}: non-inferior in {total[0]} of {total[2]}, above in {total[1]} of "
            f"{total[2]}** ({groups})."
        )
        summary.append(line)
        lines += ["", line, ""]
    if summary:
        lines += ["Summary:", "", *[f"- {s}" for s in summary], ""]
    return lines


def render(
    jobs: Sequence[Job],
    cache: Cache,
    columns: Sequence[str],
    command: str,
    seeds: Sequence[int],
) -> str:
    """The Markdown report of whatever of ``jobs`` is in the cache."""
    recs = _records(jobs, cache)
    conditions: list[Condition] = []
    for job in jobs:
        if job.condition not in conditions:
            conditions.append(job.condition)
    # in the order of CONDITIONS (the jobs run the cheap conditions first)
    conditions.sort(key=lambda c: CONDITIONS.index(c) if c in CONDITIONS else len(CONDITIONS))
    head = "| condition | " + " | ".join(columns) + " |"
    rule = "|---|" + "---|" * len(columns)
    lines = [
        "# Generalisation: the allocators in the conditions of use, against a clairvoyant bound",
        "",
        "Made by one command (resumable: finished runs are cached; `--report-only` rewrites",
        "this file from the cache):",
        "",
        f"    {command}",
        "",
        f"Evaluation seeds {_seed_text(seeds)}, **held out**: no training or tuning run used",
        "them. `oracle` is the clairvoyant reference of `agents/oracle.py`: it forks the true",
        "plant (its real future arrivals, faults and noise streams) and is **not an online",
        "method**; it bounds from below what an allocator could still gain in each condition.",
        "Intervals are paired by seed (95 % t). Cells are over the seeds that were run; a",
        "cell with fewer seeds says so (n). Software: gastwin "
        f"`{package_version()}`; a cached run counts only while every project module it loaded",
        "is unchanged (each record lists their sha256; checked record by record when this was",
        f"written; digest of the runs' module list: `{SourceCheck().digest(_all(recs))}`). The",
        "machine was shared by other jobs: the CPU times are indicative.",
        "",
        f"Runs in the cache: {_done(jobs, cache)} of the {len({j.key for j in jobs})} this "
        "command plans (one run per distinct key; a column the command gives fewer seeds, or",
        "a run not reached when it was stopped, shows as a cell with fewer seeds).",
        "",
        "The oracle here is the registered `oracle`: nearest's top 2 actions, each scored by a",
        "3-hour rollout of nearest in a fork of the true plant. It was tuned on seeds 500-502",
        "(gas_station_heavy, T = 300), never on these; 10- to 60-minute windows were worse than",
        "nearest on some of those seeds, rollouts to the end of the run 4-6.5 points above it",
        "(agents/oracle.py). Greedy-based shares need greedy and the oracle on the same seeds:",
        "they use the oracle's seeds only.",
        "",
        *acceptance(conditions, columns, recs),
        "## Completion (%), mean over seeds",
        "",
        head,
        rule,
    ]

    def comp(cond: Condition, col: str) -> dict[int, float]:
        return _metric(recs.get((cond.label, col), {}), "completion_pct")

    failures: list[str] = []
    for cond in conditions:
        cells = []
        for col in columns:
            r = recs.get((cond.label, col), {})
            fail = _failure(r)
            vals = comp(cond, col)
            if fail:
                if fail not in failures:
                    failures.append(fail)
                cells.append(f"fails ({failures.index(fail) + 1})")
            elif not vals:
                cells.append("—")
            else:
                n = len(vals)
                cells.append(
                    f"{sum(vals.values()) / n:.2f}" + ("" if n == len(seeds) else f" (n = {n})")
                )
        lines.append(f"| {cond.label} | " + " | ".join(cells) + " |")

    if failures:
        lines.append("")
        lines += [f"({i}) {text}" for i, text in enumerate(failures, 1)]
    others = [c for c in columns if c != "nearest"]
    lines += [
        "",
        "## Against nearest: paired difference of completion, points [95 % CI]",
        "",
        "| condition | " + " | ".join(others) + " |",
        "|---|" + "---|" * len(others),
    ]
    for cond in conditions:
        near = comp(cond, "nearest")
        lines.append(
            f"| {cond.label} | " + " | ".join(_gap(comp(cond, c), near) for c in others) + " |"
        )

    lines += [
        "",
        "## Share of the oracle's gain over greedy, (x - greedy) / (oracle - greedy)",
        "",
        f"On the seeds where the oracle ran; n/a where its mean gain over greedy is below "
        f"{MIN_HEADROOM} points.",
        "",
        "| condition | oracle - greedy | " + " | ".join(columns) + " |",
        "|---|---|" + "---|" * len(columns),
    ]
    for cond in conditions:
        oracle = comp(cond, "oracle")
        on = sorted(oracle)
        g = _mean_on(comp(cond, "greedy"), on)
        o = _mean_on(oracle, on)
        cells = []
        for col in columns:
            x = _mean_on(comp(cond, col), on)
            s = share(x, g, o) if on else math.nan
            cells.append("n/a" if not math.isfinite(s) else f"{s:.2f}")
        head_txt = f"{o - g:+.2f} (n = {len(on)})" if on and math.isfinite(o - g) else "—"
        lines.append(f"| {cond.label} | {head_txt} | " + " | ".join(cells) + " |")

    lines += [
        "",
        "## Charges per robot-day (ratio to nearest's)",
        "",
        head,
        rule,
    ]
    for cond in conditions:
        scenario = cond.resolve()
        days = scenario.robots.count * scenario.horizon.horizon_s / 86400.0
        near = _metric(recs.get((cond.label, "nearest"), {}), "charges")
        near_mean = sum(near.values()) / len(near) / days if near else math.nan
        cells = []
        for col in columns:
            vals = _metric(recs.get((cond.label, col), {}), "charges")
            if not vals:
                cells.append("—")
                continue
            v = sum(vals.values()) / len(vals) / days
            ratio = v / near_mean if near_mean and math.isfinite(near_mean) else math.nan
            cells.append(f"{v:.1f}" + ("" if col == "nearest" else f" ({_fmt(ratio)})"))
        lines.append(f"| {cond.label} | " + " | ".join(cells) + " |")

    lines += [
        "",
        "## CPU per decision, p95 (ms; the seeds' median), and the oracle's CPU seconds a run",
        "",
        "| condition | " + " | ".join(columns) + " | oracle s/run |",
        "|---|" + "---|" * (len(columns) + 1),
    ]
    for cond in conditions:
        cells = []
        for col in columns:
            p95 = [
                x["timing"]["p95_ms"]
                for x in recs.get((cond.label, col), {}).values()
                if "timing" in x
            ]
            cells.append(f"{sorted(p95)[len(p95) // 2]:.3f}" if p95 else "—")
        cpu = [
            x["timing"]["run_cpu_s"]
            for x in recs.get((cond.label, "oracle"), {}).values()
            if "timing" in x
        ]
        cells.append(f"{sum(cpu) / len(cpu):.0f}" if cpu else "—")
        lines.append(f"| {cond.label} | " + " | ".join(cells) + " |")
    lines.append("")
    return "\n".join(lines)


def _seed_text(seeds: Sequence[int]) -> str:
    s = sorted(seeds)
    if s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}-{s[-1]}" if len(s) > 1 else str(s[0])
    return ",".join(map(str, s))


def options_from(
    args: argparse.Namespace,
) -> tuple[list[Condition], list[str], dict[str, Path], list[int], dict[str, int]]:
    """The conditions, allocators, checkpoints, seeds and per-column seed counts the parsed
    flags ask for."""
    seeds_text = args.seeds or (QUICK_SEEDS if args.quick else DEFAULT_SEEDS)
    try:
        seeds = parse_seeds(seeds_text)
    except ValueError as err:
        raise UsageError(str(err)) from None
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    for g in groups:
        if g not in GROUPS:
            raise UsageError(f"--groups: '{g}' unknown (have: {', '.join(GROUPS)})")
    conditions = [c for c in CONDITIONS if c.group in groups]
    if args.conditions:
        wanted = [c.strip() for c in args.conditions.split(",") if c.strip()]
        labels = {c.label for c in CONDITIONS}
        for w in wanted:
            if w not in labels:
                raise UsageError(f"--conditions: '{w}' unknown (have: {', '.join(sorted(labels))})")
        conditions = [c for c in conditions if c.label in wanted]
    if args.quick:
        conditions = [
            c
            for c in conditions
            if (c.horizon_slots or 300) <= 300 and (c.robots is None or c.robots <= 8)
        ]
    allocators = [a.strip() for a in args.allocators.split(",") if a.strip()]
    from agents.experiments.runner import check_allocators
    from desim.errors import PolicyError

    try:
        check_allocators(allocators)
    except PolicyError as err:
        raise UsageError(f"--allocators: {err}") from None
    if args.workers < 1:
        raise UsageError(f"--workers: {args.workers}: need at least one")
    if args.oracle_seeds is not None and args.oracle_seeds < 1:
        raise UsageError(f"--oracle-seeds: {args.oracle_seeds}: need at least one")
    if args.stop_after_min is not None and not args.stop_after_min > 0:
        raise UsageError(f"--stop-after-min: {args.stop_after_min}: must be positive")
    checkpoints = _checkpoints(args.checkpoint)
    clash = set(checkpoints) & set(allocators)
    if clash:
        raise UsageError(f"--checkpoint: label '{sorted(clash)[0]}' is also an allocator")
    seeds_for = _seeds_for(args, [*allocators, *checkpoints])
    return conditions, allocators, checkpoints, seeds, seeds_for


def _seeds_for(args: argparse.Namespace, columns: Sequence[str]) -> dict[str, int]:
    """The columns' seed counts: ``--seeds-for ALLOC=N`` items and ``--oracle-seeds``, over
    the oracle's default of :data:`DEFAULT_ORACLE_SEEDS`."""
    out = {"oracle": DEFAULT_ORACLE_SEEDS}
    if args.oracle_seeds is not None:
        out["oracle"] = args.oracle_seeds
    for item in args.seeds_for:
        name, sep, count = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"--seeds-for: '{item}' is not ALLOC=N")
        if name not in columns:
            raise UsageError(f"--seeds-for: '{name}' is not a column (have: {', '.join(columns)})")
        try:
            n = int(count)
        except ValueError:
            raise UsageError(f"--seeds-for: '{item}': N must be a whole number") from None
        if n < 1:
            raise UsageError(f"--seeds-for: '{item}': need at least one seed")
        out[name] = n
    return out


def command_of(args: argparse.Namespace) -> str:
    """The command line that repeats this run (the flags that differ from the defaults)."""
    parts = ["python -m agents.experiments generalisation"]
    for flag, value in (
        ("--seeds", args.seeds),
        ("--groups", None if args.groups == ",".join(GROUPS) else args.groups),
        ("--conditions", args.conditions),
        (
            "--allocators",
            None if args.allocators == ",".join(DEFAULT_ALLOCATORS) else args.allocators,
        ),
        ("--oracle-seeds", args.oracle_seeds),
    ):
        if value is not None:
            parts += [flag, str(value)]
    for item in args.seeds_for:
        parts += ["--seeds-for", item]
    for item in args.checkpoint:
        parts += ["--checkpoint", item]
    if args.quick:
        parts.append("--quick")
    return " ".join(shlex.quote(p) if i else p for i, p in enumerate(parts))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: the process's); the exit status."""
    args = build_parser().parse_args(argv)
    try:
        conditions, allocators, checkpoints, seeds, seeds_for = options_from(args)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    from desim.errors import PolicyError, ScenarioError

    try:
        jobs = plan(conditions, allocators, checkpoints, seeds, seeds_for)
    except (ScenarioError, PolicyError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    cache = Cache(Path(args.out) / "cache", ("metrics",), valid=SourceCheck())
    computed = 0
    if not args.report_only:
        computed, cached = run(
            jobs,
            cache,
            args.workers,
            stop_after_s=None if args.stop_after_min is None else args.stop_after_min * 60,
            progress=not args.no_progress,
            log=Path(args.out) / "progress.log",
        )
        stale = f" ({len(cache.stale)} cached by other code, run again)" if cache.stale else ""
        print(f"jobs: {len(jobs)} planned, {computed} computed, {cached} from the cache{stale}")
    text = render(jobs, cache, [*allocators, *checkpoints], command_of(args), seeds)
    report = Path(args.report)
    report.parent.mkdir(parents=True, exist_ok=True)
    with replacing(report) as fh:
        fh.write(text)
    done = sum(1 for j in jobs if cache.get(j.key) is not None)
    print(f"written: {report} ({done} of {len(jobs)} runs in the cache)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
