"""Check the heavy-regime scenarios against their calibration targets; write the calibration page.

    python tools/calibrate_heavy.py                       # greedy, seeds 100-109, T = 300
    python tools/calibrate_heavy.py --also nearest,random --out docs/heavy_regime.md

The page goes to ``--out`` (default ``runs/calibrate_heavy/heavy_regime.md``): the tracked
``docs/heavy_regime.md`` is written only when asked for by name. One line on stderr per
finished batch of runs says how far it is (``-q`` hides them).

The targets (issue: allocation that matters), measured with greedy over the held-out seeds:
completion 78-90 %, mean wait 8-30 min, fleet distance at least 10 km, every robot charges at
least once in every run, and emergent alarms preempt. Prints one line per scenario and target
(PASS / FAIL) and writes the Markdown page with the parameters and the measured values.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from datetime import date
from pathlib import Path as FsPath

import numpy as np

from agents.evaluate import evaluate, parse_seeds
from desim.offered_load import offered_load
from desim.options import CommandParser, status
from desim.policy import make_policy
from desim.scenario import Scenario, load_scenario
from desim.station import build_station
from desim.stats import mean_ci

SCENARIOS = ("gas_station_heavy", "pathfinding_heavy")
TARGETS = (
    ("completion_pct", "completion (%)", 78.0, 90.0),
    ("mean_wait_min", "mean wait (min)", 8.0, 30.0),
    ("distance_m", "fleet distance (m)", 10_000.0, None),
)
COLUMNS = (
    ("completion_pct", "completion %"),
    ("mean_wait_min", "wait min"),
    ("time_in_system_min", "time in system min"),
    ("distance_m", "distance m"),
    ("energy_wh", "energy Wh"),
    ("charged_wh", "charged Wh"),
    ("charges", "charges"),
    ("preempted", "preemptions"),
)


def _runs(job: tuple[str, str, list[int]]) -> tuple[str, str, list[dict]]:
    scenario_name, policy_name, seeds = job
    import agents.registry  # noqa: F401 - registers the allocators of agents

    scenario = load_scenario(scenario_name)
    runs = evaluate(scenario, make_policy(policy_name, scenario), seeds)
    return scenario_name, policy_name, [m.as_row() for m in runs]


def _fmt(values: list[float]) -> str:
    mean, half = mean_ci(values)
    return f"{mean:.1f} ± {half:.1f}" if np.isfinite(half) else f"{mean:.1f} (n = 1)"


def _parameters(sc: Scenario) -> list[str]:
    r, t = sc.robots, sc.tasks
    load = offered_load(sc, build_station(sc))
    kinds = ", ".join(f"{k} {v.service_s:g} s / {v.inspect_wh:g} Wh" for k, v in t.kinds.items())
    return [
        f"- robots M = {r.count}, {r.speed_mps:g} m/s, battery {r.battery_wh:g} Wh, "
        f"{r.move_wh_per_m:g} Wh/m, idle {r.idle_w:g} W, charger {r.charge_w:g} W, "
        f"reserve {r.reserve_frac:g}",
        f"- routine chi = {t.routine_rate_per_min:g}/min; alarms {t.emergent.rate_per_min:g}/min, "
        f"deadline {t.emergent.deadline_s:g} s, service {t.emergent.service_s:g} s; "
        f"preempt = {str(t.preempt).lower()}; candidates {t.candidates}",
        f"- kinds: {kinds}",
        f"- offered load rho = {load.rho:.2f} (mean service {load.mean_service_s:.0f} s, "
        f"travel {load.mean_travel_s:.0f} s, charging share {load.charging_share_s:.0f} s)",
    ]


#: Where the page goes unless ``--out`` names another file.
DEFAULT_OUT = "runs/calibrate_heavy/heavy_regime.md"


def parser() -> CommandParser:
    p = CommandParser(prog="python tools/calibrate_heavy.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="100-109", help="held-out seeds (a list or ranges)")
    p.add_argument("--also", default="", help="more allocators to tabulate, comma-separated")
    p.add_argument("--out", default=DEFAULT_OUT, help="the Markdown page to write")
    p.add_argument("--workers", type=int, default=2, help="worker processes")
    return p


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    seeds = parse_seeds(a.seeds)
    policies = ["greedy", *[x for x in a.also.split(",") if x]]
    jobs = [(s, pol, seeds) for s in SCENARIOS for pol in policies]
    status(
        f"calibrate_heavy: {len(jobs)} batches of {len(seeds)} runs "
        f"({', '.join(policies)} on {', '.join(SCENARIOS)}), {a.workers} workers"
    )
    t0 = time.monotonic()
    results = {}
    with ProcessPoolExecutor(a.workers) as pool:
        futures = [pool.submit(_runs, job) for job in jobs]
        for k, fut in enumerate(as_completed(futures), 1):
            s, pol, runs = fut.result()
            results[(s, pol)] = runs
            status(f"  {k}/{len(jobs)}: {pol} on {s} done ({time.monotonic() - t0:.0f} s)")
    ok = True
    lines = [
        "# The heavy regime: calibration",
        "",
        "Made by `python tools/calibrate_heavy.py"
        + (f" --also {a.also}" if a.also else "")
        + (f" --seeds {a.seeds}" if a.seeds != "100-109" else "")
        + f"` on {date.today()}: seeds {seeds[0]}-{seeds[-1]}, T = 300 slots of 60 s, "
        "mean ± 95 % CI over the seeds.",
        "",
        "## Why",
        "",
        "At the default load only about 13 % of decisions offer more than one valid task and "
        "every sane allocator reaches the completion ceiling (MODEL.md section 4). The heavy "
        "scenarios are the benchmark case: services short against travel (x0.25 of the "
        "default ones), a task rate that overloads the fleet, and a battery that binds, so the "
        "energy-versus-delay trade-off that DTPPO exists for is present.",
        "",
        "The benchmark scores allocators on completion, where every routine task counts the "
        "same, and the heavy scenarios' queue weights in L say the same: routine levels 1 and "
        "2 weigh alike, alarms 4 (`lyapunov.priority_weights = [1, 1, 4]`; gas_station has "
        "[1, 2, 4]). Under gas_station's weights a drift-plus-penalty look-ahead trades "
        "completion for priority-2 service (docs/results/lookahead_probe.md); the routing "
        "planner's flow weights are the same weights, so it gets the same objective.",
        "",
        "## Robots: where the energy figures come from",
        "",
        "The robot is a legged inspection robot of the ANYmal / Spot class, the kind deployed "
        "on oil and gas sites. Hutter et al., *ANYmal - a highly mobile and dynamic quadrupedal "
        "robot* (IROS 2016), measured under 280 W at full running speed and an autonomy of "
        "more than 2 h; ANYbotics' field reports describe inspection rounds of a little over "
        "two hours before the robot docks to recharge. We take a 600 Wh battery, 280 W while "
        "walking at 1 m/s (0.078 Wh/m, the on-board load included), 150 W standing with the "
        "sensors on (inspection energy = 150 W x service time), 60 W resting, and a 600 W "
        "(1C) charger. These are order-of-magnitude figures for the class, not one product's "
        "data sheet; every one is a scenario field.",
        "",
        "## Targets (greedy)",
        "",
        "| scenario | target | range | measured | verdict |",
        "|---|---|---|---|---|",
    ]
    for s in SCENARIOS:
        runs = results[(s, "greedy")]
        for key, label, lo, hi in TARGETS:
            mean = float(np.mean([m[key] for m in runs]))
            good = mean >= lo and (hi is None or mean <= hi)
            ok &= good
            rng = f"{lo:g}-{hi:g}" if hi is not None else f">= {lo:g}"
            verdict = "PASS" if good else "FAIL"
            lines.append(f"| {s} | {label} | {rng} | {mean:.1f} | {verdict} |")
            print(f"{s}: {label} {mean:.1f} (target {rng}): {verdict}")
        robots = load_scenario(s).robots.count
        every = all(m["robots_charged"] == robots for m in runs)
        preempts = all(m["preempted"] > 0 for m in runs)
        ok &= every and preempts
        fewest = min(m["robots_charged"] for m in runs)
        lines.append(
            f"| {s} | every robot charges in every run | all {robots} | fewest {fewest} | "
            f"{'PASS' if every else 'FAIL'} |"
        )
        lines.append(
            f"| {s} | alarms preempt in every run | > 0 | fewest "
            f"{min(m['preempted'] for m in runs)} | {'PASS' if preempts else 'FAIL'} |"
        )
        print(f"{s}: every robot charges: {every}; alarms preempt: {preempts}")
    for s in SCENARIOS:
        lines += ["", f"## `{s}`", "", *_parameters(load_scenario(s)), ""]
        lines.append("| allocator | " + " | ".join(c for _, c in COLUMNS) + " |")
        lines.append("|---|" + "---|" * len(COLUMNS))
        for pol in policies:
            runs = results[(s, pol)]
            cells = [_fmt([m[k] for m in runs]) for k, _ in COLUMNS]
            lines.append(f"| {pol} | " + " | ".join(cells) + " |")
    FsPath(a.out).parent.mkdir(parents=True, exist_ok=True)
    FsPath(a.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {a.out}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
