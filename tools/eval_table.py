"""A Markdown table of allocators over held-out seeds, mean +- 95% CI (t distribution).

    python tools/eval_table.py --scenario gas_station --seeds 100-109 --out FILE.md \
        greedy random dtppo=agents/checkpoints/dtppo-gas_station.pt ...

Each entry is a registered policy name, or LABEL=CHECKPOINT. Runs in two worker processes.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from datetime import date

from agents.evaluate import HEADLINE, evaluate, parse_seeds
from desim.metrics import METRIC_LABELS
from desim.scenario import load_scenario, with_overrides
from desim.stats import ci_text, mean_ci


def _one(job: tuple[str, str, str, list[int], dict]) -> tuple[str, list[dict]]:
    label, what, scenario_name, seeds, overrides = job
    scenario = load_scenario(scenario_name)
    if overrides:
        scenario = with_overrides(scenario, **overrides)
    if what.endswith(".pt"):
        from agents.shipped import LearnedPolicy

        policy = LearnedPolicy(what, scenario)
    else:
        from desim.policy import make_policy

        policy = make_policy(what, scenario)
    return label, [m.as_row() for m in evaluate(scenario, policy, seeds)]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("entries", nargs="+")
    p.add_argument("--scenario", default="gas_station")
    p.add_argument("--seeds", default="100-109")
    p.add_argument("--rate", type=float, default=None)
    p.add_argument("--out", required=True)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args()
    seeds = parse_seeds(a.seeds)
    overrides = {"tasks.routine_rate_per_min": a.rate} if a.rate is not None else {}
    jobs = []
    for entry in a.entries:
        label, _, what = entry.partition("=")
        jobs.append((label, what or label, a.scenario, seeds, overrides))
    with ProcessPoolExecutor(a.workers) as pool:
        results = dict(pool.map(_one, jobs))
    cols = HEADLINE
    lines = [
        f"Scenario `{a.scenario}`{f', chi = {a.rate}' if a.rate else ''}, evaluation seeds {seeds[0]}-{seeds[-1]} "
        f"({len(seeds)} runs each), mean +- 95% CI. Made {date.today()} with "
        f"`python tools/eval_table.py --scenario {a.scenario} --seeds {a.seeds}"
        f"{f' --rate {a.rate}' if a.rate else ''} ...`.",
        "",
        "| allocator | " + " | ".join(METRIC_LABELS.get(c, c) for c in cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for label, runs in results.items():
        cells = []
        for c in cols:
            cells.append(ci_text(*mean_ci([r[c] for r in runs]), pm="+-"))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    with open(a.out, "w") as fh:
        fh.write(text)
    with open(a.out.rsplit(".", 1)[0] + ".json", "w") as fh:
        json.dump({k: v for k, v in results.items()}, fh, sort_keys=True)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
