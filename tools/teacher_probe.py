"""Online teachers against nearest on tuning seeds, paired by seed (issue 24; docs/results/teacher.md).

    python tools/teacher_probe.py --scenario gas_station_heavy --horizon-slots 100 \\
        --seeds 500-509 --allocator nearest --allocator twin-rollout:futures=4 \\
        --out runs/teacher/gsh-T100.jsonl
    python tools/teacher_probe.py --report runs/teacher/gsh-T100.jsonl

One process, one torch thread, the runs one after another; each finished run is appended to
``--out`` as one JSON line (its allocator spec, seed, completion, charges, decisions, forks,
CPU seconds of the run and per decision), and a run already in the file is not run again
(resumable). ``--allocator NAME[:KEY=VALUE,...]`` names a registered allocator and its
``--policy-set`` changes (repeatable); ``--stop-after-min`` starts no run after that many
minutes. ``--report FILE...`` prints, per condition, each allocator's mean completion and its
paired difference from ``nearest`` with the 95 % t interval over the common seeds, the paired
standard deviation, and the seeds needed for a +0.5-point gain to be significant at that SD.
Use tuning seeds (the held-out 93001-93010 / 94001-94010 are refused unless ``--evaluate``:
the final check of a configuration fixed on tuning seeds, never a choice among several).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def done_keys(out: Path, *fields: str) -> set[tuple]:
    """The ``fields`` of every record already in the JSON-lines file ``out`` (none if it is
    missing): what a resumed run skips."""
    if not out.exists():
        return set()
    return {tuple(json.loads(line)[f] for f in fields) for line in out.read_text().splitlines()}


def parse_spec(text: str, flag: str = "--allocator") -> tuple[str, dict[str, str]]:
    """``NAME[:KEY=VALUE,...]`` as (NAME, {KEY: VALUE}); a malformed item exits with one
    ``error:`` line naming ``flag``."""
    name, _, rest = text.partition(":")
    params: dict[str, str] = {}
    for item in filter(None, rest.split(",")):
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"error: {flag} {text}: '{item}' is not KEY=VALUE")
        params[key] = value
    return name, params


class _Timed:
    def __init__(self, policy: Any):
        self.policy, self.cpu_s = policy, []

    def reset(self, seed: int) -> None:
        self.policy.reset(seed)

    def act(self, decision: Any) -> int:
        t0 = time.process_time()
        a = self.policy.act(decision)
        self.cpu_s.append(time.process_time() - t0)
        return int(a)


def run(args: argparse.Namespace) -> int:
    import torch

    import agents.registry  # noqa: F401 - registers every allocator
    from agents.evaluate import parse_seeds, run_seed
    from desim.policy import make_policy, policy_changes
    from desim.scenario import load_scenario, with_run_options
    from desim.station import build_station

    torch.set_num_threads(1)
    scenario = with_run_options(
        load_scenario(args.scenario), horizon_slots=args.horizon_slots, robots=args.robots
    )
    station = build_station(scenario)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    done = done_keys(out, "spec", "seed")
    condition = f"{args.scenario} T={args.horizon_slots} M={scenario.robots.count}"
    start = time.monotonic()
    seeds = parse_seeds(args.seeds)
    specs = list(args.allocator)
    for seed in seeds:  # seed-major: every allocator on a seed before the next seed
        for text in specs:
            if (text, seed) in done:
                continue
            if args.stop_after_min and time.monotonic() - start > 60 * args.stop_after_min:
                print("stopped (--stop-after-min)", file=sys.stderr)
                return 0
            name, params = parse_spec(text)
            policy = make_policy(name, scenario, **params)
            timed = _Timed(policy)
            c0, w0 = time.process_time(), time.monotonic()
            sim = run_seed(scenario, timed, seed, station=station)
            cpu = time.process_time() - c0
            m = sim.metrics()
            ms = np.asarray(timed.cpu_s) * 1000.0
            rec = {
                "condition": condition,
                "spec": text,
                "params": {k: str(v) for k, v in policy_changes(name, params).items()},
                "seed": seed,
                "completion_pct": m.completion_pct,
                "charges": m.charges,
                "decisions": int(ms.size),
                "forks": int(getattr(policy, "forks", 0)),
                "run_cpu_s": cpu,
                "run_wall_s": time.monotonic() - w0,
                "p50_ms": float(np.percentile(ms, 50)) if ms.size else 0.0,
                "p95_ms": float(np.percentile(ms, 95)) if ms.size else 0.0,
            }
            with out.open("a") as f:
                f.write(json.dumps(rec) + "\n")
            print(
                f"{condition} {text} seed {seed}: {m.completion_pct:.2f} % "
                f"({cpu:.1f} CPU s, {rec['forks']} forks)",
                file=sys.stderr,
                flush=True,
            )
    return 0


def seeds_needed(sd: float, gain: float = 0.5, power: float = 0.8) -> int:
    """The fewest paired seeds for a true ``gain`` (points) with paired standard deviation
    ``sd`` to give a 95 % t interval above 0 with probability ``power`` (the t approximation:
    ``t(0.975, n-1) + t(power, n-1) <= gain sqrt(n) / sd``)."""
    from scipy import stats

    if sd <= 0:
        return 2
    n = 2
    while stats.t.ppf(0.975, n - 1) + stats.t.ppf(power, n - 1) > gain * math.sqrt(n) / sd:
        n += 1
    return n


def power_table(path: str) -> str:
    """Paired SDs of the generalist's and its teacher's gain over nearest in a
    ``tools/generalist_eval.py`` runs.json, and the seeds a +0.5 / +1.0 gain needs."""
    lines = [
        "| condition | allocator | n | mean - nearest | paired SD | seeds for +0.5 | seeds for +1.0 |",
        "|---|---|---|---|---|---|---|",
    ]
    for cond in json.loads(Path(path).read_text()):
        near = {r["seed"]: r["completion_pct"] for r in cond["runs"]["nearest"]}
        for name in ("generalist", "teacher"):
            mine = {r["seed"]: r["completion_pct"] for r in cond["runs"].get(name, [])}
            d = np.array([mine[s] - near[s] for s in near if s in mine])
            if d.size < 2:
                continue
            sd = float(d.std(ddof=1))
            lines.append(
                f"| {cond['condition']} | {name} | {d.size} | {d.mean():+.2f} | {sd:.2f} | "
                f"{seeds_needed(sd)} | {seeds_needed(sd, 1.0)} |"
            )
    return "\n".join(lines)


def diagnose(args: argparse.Namespace) -> int:
    """Along a nearest run of each seed, at every ``--every``-th decision with a choice: the
    twin's per-future values of nearest's two candidates over ``--futures`` sampled futures,
    and the value of each on the plant's true future (the oracle's), as JSON lines."""
    import torch

    import agents.registry  # noqa: F401 - registers every allocator
    from agents.evaluate import parse_seeds
    from agents.oracle import OraclePolicy
    from agents.teacher import TwinRolloutPolicy
    from desim.policy import make_policy
    from desim.scenario import load_scenario, with_run_options
    from desim.sim import Simulation
    from desim.station import build_station

    torch.set_num_threads(1)
    scenario = with_run_options(
        load_scenario(args.scenario), horizon_slots=args.horizon_slots, robots=args.robots
    )
    station = build_station(scenario)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for seed in parse_seeds(args.seeds):
        twin = TwinRolloutPolicy(scenario, futures=args.futures, horizon_s=args.horizon_s)
        arrivals = TwinRolloutPolicy(
            scenario, futures=args.futures, horizon_s=args.horizon_s, true_arrivals=True
        )
        oracle = OraclePolicy(scenario, horizon_s=args.horizon_s)
        for p in (twin, arrivals, oracle):
            p.reset(seed)
        nearest = make_policy("nearest", scenario)
        nearest.reset(seed)
        sim = Simulation(scenario, seed=seed, station=station)
        seen = 0
        while (d := sim.run_until_decision(sim.horizon_s)) is not None:
            chosen = twin.candidates(d)
            if len(chosen) > 1:
                seen += 1
                if seen % args.every == 0:
                    c0 = time.process_time()
                    per = twin.per_future(d, chosen)
                    per_arr = arrivals.per_future(d, chosen)
                    true = oracle.values(d, chosen)
                    rec = {
                        "seed": seed,
                        "t": d.t,
                        "robot": d.robot,
                        "candidates": chosen,
                        "twin": {str(a): [v[0] for v in per[a]] for a in chosen},
                        "true_arrivals": {str(a): [v[0] for v in per_arr[a]] for a in chosen},
                        "oracle": {str(a): true[a][0] for a in chosen},
                        "cpu_s": time.process_time() - c0,
                    }
                    with out.open("a") as f:
                        f.write(json.dumps(rec) + "\n")
                    print(f"seed {seed} t {d.t:.0f}: {rec['cpu_s']:.1f} s", file=sys.stderr)
            sim.answer(d, nearest.act(d))
    return 0


def diagnosis(files: list[str]) -> str:
    """What the sampled futures say about the choice between nearest's two candidates,
    against what the true future says."""
    from desim.stats import mean_ci

    recs = [json.loads(line) for f in files for line in Path(f).read_text().splitlines() if line]
    rows = []
    for source in ("twin", "true_arrivals"):
        agree = informative = clear = 0
        t_abs, sd_all, gain_all = [], [], []
        picked, picked_gated = [], []  # true gain of the look-ahead's pick over nearest's
        for r in recs:
            a0, a1 = (str(a) for a in r["candidates"][:2])
            d = np.array(r[source][a1]) - np.array(r[source][a0])
            truth = r["oracle"][a1] - r["oracle"][a0]
            m = float(d.mean())
            sd = float(d.std(ddof=1))
            se = sd / math.sqrt(d.size)
            sd_all.append(sd)
            gain_all.append(m)
            t_abs.append(abs(m) / se if se > 0 else (0.0 if m == 0 else math.inf))
            if truth != 0:
                informative += 1
                agree += int(np.sign(m) == np.sign(truth))
            clear += int(se > 0 and abs(m) > 2 * se)
            picked.append(truth if m > 0 else 0.0)
            picked_gated.append(truth if se > 0 and m > 2 * se else 0.0)
        rows.append(
            f"| {source} | {len(recs)} | {np.mean(np.abs(gain_all)):.2f} | "
            f"{np.median(sd_all):.2f} | {np.median(t_abs):.2f} | {clear} | "
            f"{agree} / {informative} | {np.mean(picked):+.2f} | {np.mean(picked_gated):+.2f} |"
        )
    truth = [
        r["oracle"][str(r["candidates"][1])] - r["oracle"][str(r["candidates"][0])] for r in recs
    ]
    m, h = mean_ci(np.abs(truth))
    head = (
        "| futures | decisions | mean abs gain (tasks) | median per-future SD of the gain | "
        "median abs t | abs t > 2 | sign agrees with the true future (where it is not 0) | "
        "true gain of its pick, tasks a decision | the same, gated at t > 2 |\n"
        "|---|---|---|---|---|---|---|---|---|"
    )
    return (
        head + "\n" + "\n".join(rows) + f"\n\ntrue future: mean abs gain {m:.2f} +- {h:.2f} tasks"
    )


def report(files: list[str], baseline: str = "nearest") -> str:
    """The paired comparison of every allocator in ``files`` with ``baseline``, as Markdown."""
    from desim.stats import mean_ci

    rows: list[dict[str, Any]] = []
    for f in files:
        rows += [json.loads(line) for line in Path(f).read_text().splitlines() if line]
    lines = [
        "| condition | allocator | n | mean | - nearest [95 % CI] | paired SD | "
        "seeds for +0.5 | CPU s/run | ms/decision p50 / p95 |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for cond in dict.fromkeys(r["condition"] for r in rows):
        by: dict[str, dict[int, dict[str, Any]]] = {}
        for r in rows:
            if r["condition"] == cond:
                by.setdefault(r["spec"], {})[r["seed"]] = r
        base = by.get(baseline, {})
        for spec, runs in by.items():
            seeds = sorted(runs)
            mean = float(np.mean([runs[s]["completion_pct"] for s in seeds]))
            cpu = float(np.mean([runs[s]["run_cpu_s"] for s in seeds]))
            p50 = float(np.median([runs[s]["p50_ms"] for s in seeds]))
            p95 = float(np.median([runs[s]["p95_ms"] for s in seeds]))
            diff_cell = sd_cell = need_cell = ""
            common = [s for s in seeds if s in base]
            if spec != baseline and len(common) >= 2:
                d = [runs[s]["completion_pct"] - base[s]["completion_pct"] for s in common]
                m, h = mean_ci(d)
                sd = float(np.std(d, ddof=1))
                diff_cell = f"{m:+.2f} [{m - h:+.2f}, {m + h:+.2f}] (n = {len(common)})"
                sd_cell = f"{sd:.2f}"
                need_cell = str(seeds_needed(sd))
            lines.append(
                f"| {cond} | {spec} | {len(seeds)} | {mean:.2f} | {diff_cell} | {sd_cell} | "
                f"{need_cell} | {cpu:.1f} | {p50:.2f} / {p95:.1f} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="gas_station_heavy")
    p.add_argument("--horizon-slots", type=int, default=300)
    p.add_argument("--robots", type=int, default=None)
    p.add_argument("--seeds", default="500-504")
    p.add_argument("--allocator", action="append", default=[])
    p.add_argument("--out", default="runs/teacher/probe.jsonl")
    p.add_argument("--stop-after-min", type=float, default=None)
    p.add_argument("--report", nargs="+", default=None, metavar="FILE")
    p.add_argument("--diagnose", action="store_true", help="the choice's evidence, per decision")
    p.add_argument("--diagnosis", nargs="+", default=None, metavar="FILE")
    p.add_argument("--futures", type=int, default=16, help="--diagnose: sampled futures")
    p.add_argument("--horizon-s", type=float, default=10800.0, help="--diagnose: window")
    p.add_argument("--every", type=int, default=10, help="--diagnose: every n-th choice")
    p.add_argument(
        "--evaluate",
        action="store_true",
        help="allow the held-out seeds (a final evaluation of a configuration fixed before)",
    )
    p.add_argument("--power", default=None, metavar="RUNS_JSON", help="the seeds-needed table")
    args = p.parse_args(argv)
    if args.power:
        print(power_table(args.power))
        return 0
    if args.report:
        print(report(args.report))
        return 0
    if args.diagnosis:
        print(diagnosis(args.diagnosis))
        return 0
    if not args.allocator and not args.diagnose:
        p.error("--allocator: name at least one (e.g. nearest)")
    held_out = set(range(93001, 93011)) | set(range(94001, 94011))
    from agents.evaluate import parse_seeds

    if held_out & set(parse_seeds(args.seeds)) and not args.evaluate:
        print("error: --seeds: held-out evaluation seeds are not for tuning", file=sys.stderr)
        return 2
    return diagnose(args) if args.diagnose else run(args)


if __name__ == "__main__":
    sys.exit(main())
