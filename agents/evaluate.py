"""``python -m agents.evaluate``: metrics of an allocator over seeds, with 95% intervals.

    python -m agents.evaluate --checkpoint runs/dtppo/policy.pt --scenario gas_station --seeds 100-109
    python -m agents.evaluate --policy greedy --scenario gas_station --seeds 100,101,102

Evaluation seeds should be held out from the training seeds (training uses seeds from
``seed * 1000`` upward in steps of 10,007; evaluation defaults to 100-109).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from typing import Any

from desim.cli import CommandParser
from desim.errors import PolicyError, ScenarioError
from desim.metrics import METRIC_LABELS
from desim.policy import Policy, make_policy
from desim.scenario import Scenario, load_scenario, with_run_options
from desim.sim import Simulation
from desim.station import StationMap, build_station
from desim.stats import ci_text, mean_ci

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
    """'100-109' or '1,2,5' or a mix: '1,4-6'."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if "-" in part:
            lo, hi = part.split("-", 1)
            seeds.extend(range(int(lo), int(hi) + 1))
        elif part:
            seeds.append(int(part))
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
) -> list[dict[str, Any]]:
    """One :func:`run_seed` per seed; returns the metrics dictionaries."""
    station = station if station is not None else build_station(scenario)
    return [run_seed(scenario, policy, seed, station=station).metrics() for seed in seeds]


def summary(runs: list[dict[str, Any]]) -> dict[str, tuple[float, float]]:
    """Mean and 95% half-width of each headline metric (half-width NaN for one run)."""
    return {key: mean_ci([m[key] for m in runs]) for key in HEADLINE}


def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m agents.evaluate", description=__doc__.splitlines()[0])
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", help="a checkpoint file (PPO or DQN)")
    who.add_argument("--policy", help="a registered allocator name")
    p.add_argument("--scenario", default="gas_station")
    p.add_argument("--seeds", default="100-109")
    p.add_argument("--horizon-slots", type=int, default=None)
    p.add_argument("--rate", type=float, default=None, help="routine task rate chi (1/min)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        scenario = with_run_options(
            load_scenario(args.scenario), horizon_slots=args.horizon_slots, rate=args.rate
        )
        seeds = parse_seeds(args.seeds)
        if args.checkpoint:
            from agents.learned import LearnedPolicy

            policy: Policy = LearnedPolicy(args.checkpoint, scenario)
        else:
            policy = make_policy(args.policy, scenario)
        runs = evaluate(scenario, policy, seeds)
    except (ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    table = summary(runs)
    if args.json:
        # one run has no interval: its half-width is null in JSON (NaN is not JSON)
        halves = {k: (m, h if math.isfinite(h) else None) for k, (m, h) in table.items()}
        print(json.dumps({"seeds": seeds, "summary": halves, "runs": runs}, sort_keys=True))
        return 0
    name = args.checkpoint or args.policy
    print(
        f"{name} on {scenario.name}, seeds {seeds[0]}..{seeds[-1]} ({len(seeds)} runs), mean +- 95% CI"
    )
    for key, (mean, half) in table.items():
        print(f"  {METRIC_LABELS.get(key, key):28s} {ci_text(mean, half, digits=3, pm='+-')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
