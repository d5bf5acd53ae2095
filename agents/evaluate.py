"""``python -m agents.evaluate``: metrics of an allocator over seeds, with 95% intervals.

    python -m agents.evaluate --checkpoint runs/dtppo/policy.pt --scenario gas_station --seeds 100-109
    python -m agents.evaluate --policy greedy --scenario gas_station --seeds 100,101,102
    python -m agents.evaluate --checkpoint runs/m6/policy.pt --robots 6 --seeds 100-119 --workers 2

Evaluation seeds should be held out from the training seeds (training uses seeds from
``seed * 1000`` upward in steps of 10,007; evaluation defaults to 100-109).
"""

from __future__ import annotations

import json
import logging
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from desim.cli import CommandParser
from desim.errors import PolicyError, ScenarioError
from desim.metrics import METRIC_LABELS, RunMetrics
from desim.options import (
    add_policy_set_option,
    add_scenario_options,
    policy_sets_from_args,
    scenario_from_args,
)
from desim.policy import Policy, make_policy, policy_changes
from desim.scenario import Scenario
from desim.sim import Simulation
from desim.station import StationMap, build_station
from desim.stats import ci_text, mean_ci

log = logging.getLogger(__name__)

HEADLINE = (
    "completion_pct",
    "ceiling_pct",
    "emergent_on_time_pct",
    "energy_wh",
    "mean_wait_min",
    "completion_min",
    "cost",
    "distance_m",
    "mean_backlog",
    "mean_deficit_wh",
)
#: (metric key, column label, decimals) of the heavy-regime tables (benchmarks/allocators.py,
#: tools/heavy_table.py): completion and the time in system first, then what they cost
HEAVY_METRICS = (
    ("completion_pct", "completion %", 1),
    ("time_in_system_min", "time in system min", 1),
    ("mean_wait_min", "wait min", 1),
    ("distance_m", "distance m", 0),
    ("energy_wh", "energy Wh", 0),
    ("charged_wh", "charged Wh", 0),
)


def parse_seeds(text: str) -> list[int]:
    """'100-109' or '1,2,5' or a mix: '1,4-6'; bad text raises ValueError naming --seeds."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                lo, hi = (int(v) for v in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            elif part:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(
                f"--seeds: '{part}' is not a seed or a range of seeds (such as 100-109 or 1,4-6)"
            ) from None
    if not seeds:
        raise ValueError(f"--seeds: '{text}' names no seed")
    return seeds


def run_seed(
    scenario: Scenario, policy: Policy, seed: int, *, station: StationMap | None = None
) -> Simulation:
    """One evaluation run, the same for every caller (this command, ``tools/eval_table.py``,
    ``benchmarks/allocators.py``, the experiment runner): a fresh plant on ``seed``, the policy
    reset to ``seed``, run to the horizon. ``station`` may be shared between runs."""
    sim = Simulation(scenario, seed=seed, station=station)
    policy.reset(seed)
    return sim.run(policy)


def evaluate(
    scenario: Scenario,
    policy: Policy,
    seeds: Sequence[int],
    *,
    station: StationMap | None = None,
    progress: bool = False,
) -> list[RunMetrics]:
    """One :func:`run_seed` per seed; returns their metrics."""
    station = station if station is not None else build_station(scenario)
    runs = []
    for seed in tqdm(seeds, desc="evaluate", unit="run", disable=not progress, leave=False):
        runs.append(run_seed(scenario, policy, seed, station=station).metrics())
        log.debug("seed %d: completion %.2f %%", seed, runs[-1].completion_pct)
    return runs


@dataclass(frozen=True)
class PolicySpec:
    """What a worker needs to build the allocator itself (a policy need not pickle)."""

    scenario_json: str
    checkpoint: str | None = None
    policy: str | None = None
    policy_params: tuple[tuple[str, Any], ...] = ()  # (name, value) changed from the defaults

    def build(self) -> tuple[Scenario, Policy]:
        """The scenario and the allocator this spec names (a checkpoint or a registered name)."""
        scenario = Scenario.model_validate_json(self.scenario_json)
        if self.checkpoint is not None:
            from agents.shipped import LearnedPolicy

            return scenario, LearnedPolicy(self.checkpoint, scenario)
        assert self.policy is not None
        return scenario, make_policy(self.policy, scenario, **dict(self.policy_params))


_WORKER: dict[str, Any] = {}


def _worker_run(spec: PolicySpec, seed: int) -> RunMetrics:
    """One seed in a worker process; the allocator and station are built once per process."""
    if _WORKER.get("spec") != spec:
        scenario, policy = spec.build()
        _WORKER.update(spec=spec, scenario=scenario, policy=policy, station=build_station(scenario))
    return run_seed(
        _WORKER["scenario"], _WORKER["policy"], seed, station=_WORKER["station"]
    ).metrics()


def evaluate_parallel(
    spec: PolicySpec, seeds: Sequence[int], workers: int, *, progress: bool = False
) -> list[RunMetrics]:
    """:func:`evaluate` over ``workers`` processes: the same runs in seed order (each run
    resets its allocator to its seed, so which process ran it changes nothing)."""
    from agents.pool import TaskPool

    runs: dict[int, RunMetrics] = {}
    bar = tqdm(total=len(seeds), desc="evaluate", unit="run", disable=not progress, leave=False)
    with TaskPool("evaluation", _worker_run, workers) as pool:
        for i, metrics in pool.imap_unordered((spec, seed) for seed in seeds):
            runs[i] = metrics
            bar.update(1)
    bar.close()
    return [runs[i] for i in range(len(seeds))]


def summary(runs: Sequence[RunMetrics]) -> dict[str, tuple[float, float]]:
    """Mean and 95% half-width of each headline metric (half-width NaN for one run)."""
    rows = [m.as_row() for m in runs]
    return {key: mean_ci([row[key] for row in rows]) for key in HEADLINE}


def build_parser() -> CommandParser:
    """The command-line parser of this command."""
    p = CommandParser(prog="python -m agents.evaluate", description=__doc__.splitlines()[0])
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", metavar="FILE", help="a checkpoint file (PPO or DQN)")
    who.add_argument("--policy", metavar="NAME", help="a registered allocator name")
    add_policy_set_option(p)
    add_scenario_options(p)
    p.add_argument(
        "--seeds",
        default="100-109",
        help="evaluation seeds: a list or ranges such as 1,4-6 (held out from training)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        metavar="W",
        help="worker processes running the seeds (0: in this process; same results)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (summary and runs)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: the process's); the exit status."""
    args = build_parser().parse_args(argv)
    progress = not (args.no_progress or args.quiet or args.json) and sys.stderr.isatty()
    try:
        if args.workers < 0:
            raise ValueError(f"--workers: {args.workers} is negative")
        scenario = scenario_from_args(args)
        seeds = parse_seeds(args.seeds)
        sets = policy_sets_from_args(args)
        changes: dict[str, Any] = {}
        if args.checkpoint:
            if sets:
                raise ValueError("--policy-set: a checkpoint has no parameters (use --policy)")
            from agents.shipped import LearnedPolicy

            policy: Policy = LearnedPolicy(args.checkpoint, scenario)
        else:
            changes = policy_changes(args.policy, sets)
            policy = make_policy(args.policy, scenario, **changes)
        log.info("evaluating on %s, %d seeds, %d workers", scenario.name, len(seeds), args.workers)
        if args.workers > 1 and len(seeds) > 1:
            spec = PolicySpec(
                scenario.model_dump_json(), args.checkpoint, args.policy, tuple(changes.items())
            )
            runs = evaluate_parallel(spec, seeds, args.workers, progress=progress)
        else:
            runs = evaluate(scenario, policy, seeds, progress=progress)
    except (ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    table = summary(runs)
    if args.json:
        # one run has no interval: its half-width is null in JSON (NaN is not JSON)
        halves = {k: (m, h if math.isfinite(h) else None) for k, (m, h) in table.items()}
        out: dict[str, Any] = {
            "seeds": seeds,
            "summary": halves,
            "runs": [m.as_row() for m in runs],
        }
        about = getattr(policy, "checkpoint_info", None)  # a learned allocator's file
        if isinstance(about, dict):
            out["checkpoint"] = about
        print(json.dumps(out, sort_keys=True))
        return 0
    from desim.report import print_table

    name = args.checkpoint or args.policy
    rows = [
        (METRIC_LABELS.get(key, key), ci_text(mean, half, digits=3, pm="+-"))
        for key, (mean, half) in table.items()
    ]
    title = f"{name} on {scenario.name}, seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} runs)"
    print_table(rows, title, head=("metric", "mean +- 95% CI"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
