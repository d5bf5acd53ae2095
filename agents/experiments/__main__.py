"""``python -m agents.experiments``: the paper's Tables 3-5 and Figs. 8-9, with a report.

    python -m agents.experiments all                        # 10 seeds from 100, shipped checkpoints
    python -m agents.experiments table5 fig8 --seeds 20 --workers 2
    python -m agents.experiments all --quick                # 2 seeds, T = 60: a first look
    python -m agents.experiments all --retrain --train-seeds 3 --executor ray

Writes ``results.csv``, ``tableN.md``, ``figN.md``, ``figN.png`` and ``REPORT.md`` to
``--out`` (default ``runs/experiments``); finished jobs are cached in ``--out/cache`` so a
sweep that stopped resumes where it stopped. Bad input prints one line ``error: ...`` naming
the option and exits with status 2.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import shlex
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from agents.evaluate import parse_seeds
from agents.experiments.claims import DEFAULT_MARGIN
from agents.experiments.executors import LocalExecutor, RayExecutor
from agents.experiments.render import write_report
from agents.experiments.results import load_results, write_results_csv
from agents.experiments.runner import check_allocators, run_sweep
from agents.experiments.spec import (
    DEFAULT_SEED_BASE,
    DEFAULT_SEEDS,
    DEFAULT_TRAIN_SEEDS,
    EXPERIMENT_NAMES,
    QUICK_SEEDS,
    REGIMES,
    Options,
    experiment_spec,
)
from desim.cli import CommandParser
from desim.errors import PolicyError, ScenarioError
from desim.scenario import load_scenario


class UsageError(ValueError):
    """Bad command-line input (exit status 2)."""


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``python -m agents.experiments``."""
    p = CommandParser(prog="python -m agents.experiments", description=__doc__.splitlines()[0])
    p.add_argument(
        "experiments", nargs="+", metavar="EXPERIMENT", help=f"{', '.join(EXPERIMENT_NAMES)} or all"
    )
    p.add_argument(
        "--seeds",
        default=None,
        help=f"number of evaluation seeds from --seed-base (default {DEFAULT_SEEDS}, "
        f"{QUICK_SEEDS} with --quick), or an explicit list such as 100-109 or 1,4-6",
    )
    p.add_argument("--seed-base", type=int, default=DEFAULT_SEED_BASE, help="first evaluation seed")
    p.add_argument("--train-seeds", type=int, default=DEFAULT_TRAIN_SEEDS, help="K, with --retrain")
    p.add_argument("--retrain", action="store_true", help="retrain learned allocators per setting")
    p.add_argument(
        "--total-steps",
        type=int,
        default=None,
        help="training steps with --retrain (default: the trainer's)",
    )
    p.add_argument("--quick", action="store_true", help="2 seeds, short horizons, fewer points")
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local process pool or Ray (the same bytes either way)",
    )
    p.add_argument(
        "--ray-address", default=None, help="a running Ray cluster (with --executor ray)"
    )
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="worker processes (0: in this process, or with --executor ray one task per CPU; "
        "the same results for any number)",
    )
    p.add_argument("--out", default="runs/experiments", help="output folder (cache in OUT/cache)")
    p.add_argument(
        "--regime",
        choices=REGIMES,
        default="heavy",
        help="heavy (default: the benchmark, docs/heavy_regime.md) or default (the sanity case)",
    )
    p.add_argument("--scenario", default=None, help="run every experiment on this scenario")
    p.add_argument(
        "--allocators", default=None, help="comma-separated: these allocators in every experiment"
    )
    p.add_argument(
        "--margin",
        type=float,
        default=DEFAULT_MARGIN,
        help=f"non-inferiority margin of the robustness claims, points ({DEFAULT_MARGIN:+g})",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _experiments(names: Sequence[str]) -> tuple[str, ...]:
    """The named experiments ('all' = every one), in their canonical order."""
    chosen: set[str] = set()
    for name in names:
        if name == "all":
            chosen.update(EXPERIMENT_NAMES)
        elif name in EXPERIMENT_NAMES:
            chosen.add(name)
        else:
            raise UsageError(
                f"experiment '{name}': unknown (have: {', '.join(EXPERIMENT_NAMES)}, all)"
            )
    return tuple(n for n in EXPERIMENT_NAMES if n in chosen)


def _seeds(text: str | None, base: int, quick: bool) -> tuple[int, ...]:
    """``--seeds``: a count from ``--seed-base``, or an explicit list (parse_seeds)."""
    if base < 0:
        raise UsageError(f"--seed-base: {base} is negative")
    if text is None:
        count = QUICK_SEEDS if quick else DEFAULT_SEEDS
        return tuple(range(base, base + count))
    text = text.strip()
    if text.isdigit():
        if int(text) < 1:
            raise UsageError(f"--seeds: {text}: need at least one seed")
        return tuple(range(base, base + int(text)))
    try:
        seeds = parse_seeds(text)
    except ValueError:
        raise UsageError(
            f"--seeds: '{text}' is neither a count nor a list such as 100-109 or 1,4-6"
        ) from None
    if any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds: '{text}' has a negative or repeated seed")
    return tuple(seeds)


def options_from(args: argparse.Namespace) -> Options:
    """Check every option; raises UsageError naming the option."""
    experiments = _experiments(args.experiments)
    seeds = _seeds(args.seeds, args.seed_base, args.quick)
    if args.train_seeds < 1:
        raise UsageError(f"--train-seeds: {args.train_seeds}: need at least one")
    if args.total_steps is not None and args.total_steps < 1:
        raise UsageError(f"--total-steps: {args.total_steps}: must be positive")
    if not (math.isfinite(args.margin) and args.margin <= 0):
        raise UsageError(f"--margin: {args.margin}: must be a finite number of points <= 0")
    if args.workers < 0:
        raise UsageError(f"--workers: {args.workers} is negative")
    if args.ray_address and args.executor != "ray":
        raise UsageError("--ray-address: only with --executor ray")
    if args.retrain and args.regime == "heavy" and args.scenario is None:
        raise UsageError(
            "--retrain: the heavy regime's set-network checkpoints come from "
            "tools/train_heavy.sh (imitation, then PPO); use --regime default or --scenario"
        )
    if args.executor == "ray" and importlib.util.find_spec("ray") is None:
        raise UsageError(
            "--executor ray: ray is not installed (pip install 'gastwin[ray]', i.e. ray==2.53.0)"
        )
    if args.scenario is not None:
        try:
            load_scenario(args.scenario)
        except ScenarioError as err:
            raise UsageError(f"--scenario: {err}") from None
    allocators = None
    if args.allocators is not None:
        allocators = tuple(a.strip() for a in args.allocators.split(",") if a.strip())
        if not allocators:
            raise UsageError(f"--allocators: '{args.allocators}' names no allocator")
        try:
            check_allocators(allocators)
        except PolicyError as err:
            raise UsageError(f"--allocators: {err}") from None
    return Options(
        experiments=experiments,
        seeds=seeds,
        quick=args.quick,
        scenario=args.scenario,
        allocators=allocators,
        retrain=args.retrain,
        train_seeds=args.train_seeds,
        total_steps=args.total_steps,
        regime=args.regime,
    )


def command_of(options: Options, args: argparse.Namespace) -> str:
    """The command that makes these results (only the options that change a result, so the
    report is the same whichever executor or worker count ran it)."""
    parts = ["python -m agents.experiments", *options.experiments]
    if args.seeds is not None:
        parts += ["--seeds", args.seeds]
    if args.seed_base != DEFAULT_SEED_BASE:
        parts += ["--seed-base", str(args.seed_base)]
    if args.margin != DEFAULT_MARGIN:
        parts += ["--margin", f"{args.margin:g}"]
    if options.quick:
        parts.append("--quick")
    parts += ["--regime", options.regime]
    if options.scenario:
        parts += ["--scenario", options.scenario]
    if options.allocators:
        parts += ["--allocators", ",".join(options.allocators)]
    if options.retrain:
        parts += ["--retrain", "--train-seeds", str(options.train_seeds)]
        if options.total_steps is not None:
            parts += ["--total-steps", str(options.total_steps)]
    return " ".join(shlex.quote(p) if i else p for i, p in enumerate(parts))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep the arguments ask for, write its outputs, print a summary."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["generalisation"]:
        from agents.experiments.generalisation import main as generalisation

        return generalisation(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        options = options_from(args)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    workers = args.workers
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    executor = (
        RayExecutor(workers, args.ray_address) if args.executor == "ray" else LocalExecutor(workers)
    )
    try:
        with executor:
            result = run_sweep(
                options, out, executor, progress=not (args.no_progress or args.quiet)
            )
    except (ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"interrupted: finished jobs are cached in {out / 'cache'}; the same command resumes",
            file=sys.stderr,
        )
        return 130
    csv_path = out / "results.csv"
    write_results_csv(result.rows, csv_path)
    titles = {name: experiment_spec(name, options).title for name in options.experiments}
    written = write_report(
        load_results(csv_path), out, command_of(options, args), titles, margin=args.margin
    )
    wall = time.perf_counter() - start
    print(f"results: {csv_path} ({len(result.rows)} rows)")
    print("written: " + ", ".join(p.name for p in written) + f" in {out}")
    print(
        f"jobs: {result.unique} distinct evaluation runs, {result.computed} computed, "
        f"{result.cached} from the cache ({executor.name} executor, {workers} workers)"
    )
    if options.retrain:
        print(f"training: {result.trained} trained, {result.train_cached} from the cache")
    if result.warnings:
        print(f"warnings: {len(result.warnings)} (on stderr)")
    print(f"wall time: {wall:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
