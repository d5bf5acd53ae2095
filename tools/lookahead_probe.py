"""How the look-ahead's settings change what it completes (the probe behind its defaults).

    python tools/lookahead_probe.py --seeds 100-101 --out docs/results/lookahead_probe.md

Runs :class:`agents.lookahead.LookaheadPolicy` over the ``nearest`` rule on
``gas_station_heavy`` with one sampled future or three, a 15- or 10-minute horizon, and the
scenario's queue weights or gas_station's (routine priority 2 weighted twice), beside
``nearest`` itself, seed by seed. One job per configuration and seed, in ``--workers``
processes.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from datetime import date
from pathlib import Path as FsPath

import numpy as np

from agents.evaluate import parse_seeds
from desim.options import CommandParser
from desim.scenario import load_scenario, with_overrides
from desim.sim import Simulation

#: (label, LookaheadPolicy keyword arguments or None for the base alone, scenario overrides)
CONFIGS: tuple[tuple[str, dict | None, dict], ...] = (
    ("nearest (the base)", None, {}),
    (
        "1 future, 15 min, k 3 + nearest, weights 1-2-4",
        {"samples": 1, "horizon_s": 900.0, "k": 3, "nearest": True},
        {"lyapunov.priority_weights": [1.0, 2.0, 4.0]},
    ),
    (
        "3 futures, 15 min, k 2, weights 1-2-4",
        {"samples": 3, "horizon_s": 900.0, "k": 2},
        {"lyapunov.priority_weights": [1.0, 2.0, 4.0]},
    ),
    ("1 future, 10 min, k 2, weights 1-1-4", {"samples": 1, "horizon_s": 600.0, "k": 2}, {}),
    ("3 futures, 10 min, k 2, weights 1-1-4 (the defaults)", {}, {}),
)


def run_one(job: tuple[int, int]) -> tuple[int, int, float, float]:
    index, seed = job
    import agents.registry  # noqa: F401
    from agents.lookahead import LookaheadPolicy
    from desim.policy import make_policy

    _label, kwargs, overrides = CONFIGS[index]
    scenario = with_overrides(load_scenario("gas_station_heavy"), **overrides)
    if kwargs is None:
        policy = make_policy("nearest", scenario)
    else:
        policy = LookaheadPolicy(scenario, base="nearest", **kwargs)
    sim = Simulation(scenario, seed=seed)
    policy.reset(seed)
    sim.run(policy)
    m = sim.metrics()
    return index, seed, float(m.completion_pct), float(m.time_in_system_min)


def main() -> int:
    p = CommandParser(prog="python tools/lookahead_probe.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100-101", help="seeds (a list or ranges)")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    p.add_argument(
        "--out",
        default="runs/lookahead_probe/lookahead_probe.md",
        help="the Markdown table to write (docs/results/lookahead_probe.md is the shipped one)",
    )
    a = p.parse_args()
    seeds = parse_seeds(a.seeds)
    jobs = [(i, s) for i in range(len(CONFIGS)) for s in seeds]
    with ProcessPoolExecutor(a.workers) as pool:
        rows = list(pool.map(run_one, jobs))
    by = {(i, s): (c, t) for i, s, c, t in rows}
    head = " | ".join(f"seed {s}" for s in seeds)
    lines = [
        f"Look-ahead over `nearest` on `gas_station_heavy`: completion % (time in system, min) "
        f"per seed. Made {date.today()} with `python tools/lookahead_probe.py --seeds {a.seeds}`.",
        "",
        f"| configuration | {head} | mean completion |",
        "|---|" + "---|" * (len(seeds) + 1),
    ]
    for i, (label, _kw, _ov) in enumerate(CONFIGS):
        cells = [f"{by[(i, s)][0]:.1f} ({by[(i, s)][1]:.1f})" for s in seeds]
        mean = np.mean([by[(i, s)][0] for s in seeds])
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {mean:.1f} |")
    text = "\n".join(lines) + "\n"
    FsPath(a.out).parent.mkdir(parents=True, exist_ok=True)
    FsPath(a.out).write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
