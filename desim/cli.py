"""``python -m desim.scenario``: run a scenario with an allocator and print its metrics.

With no argument it runs the built-in ``gas_station`` scenario with its default allocator
(the scenario's ``policy`` field; the shipped scenarios name the best measured one). Bad input (unknown scenario, field or policy, out-of-range value, unreadable map,
unreachable point) prints one line ``error: ...`` naming the field or file and exits 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import shlex
import sys
from collections.abc import Sequence
from typing import Any

from desim.errors import PolicyError, ScenarioError
from desim.export import ROBOT_FIELDS, TASK_FIELDS, RunTables, check_writable, write_csv
from desim.load import offered_load
from desim.options import (
    DEFAULT_SCENARIO,
    CommandParser,
    add_scenario_options,
    given_scenario_options,
    parse_sets,
    scenario_from_args,
    status,
)
from desim.policy import available_policies, make_policy
from desim.scenario import Scenario, builtin_names, load_scenario, with_overrides, with_run_options
from desim.sim import Simulation
from desim.station import build_station
from desim.trace import Recorder
from planning import MapFormatError
from planning.fieldstore import ENV_STORE

__all__ = [
    "DEFAULT_SCENARIO",
    "CommandParser",
    "default_policy",
    "main",
    "parse_sets",
    "run_scenario",
    "scenario_from_args",
    "with_run_options",
]

log = logging.getLogger(__name__)

#: what --view passes on to ``python -m web_viewer`` besides the scenario options
VIEW_OPTIONS = ("policy", "seed", "port")


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="python -m desim.scenario", description=__doc__.splitlines()[0])
    add_scenario_options(p)
    p.add_argument(
        "--policy",
        default=None,
        metavar="NAME",
        help="allocator (default: the scenario's policy field; see --list)",
    )
    p.add_argument(
        "--seed", type=int, default=None, metavar="N", help="run seed (default: the scenario's)"
    )
    p.add_argument("--trace", default=None, metavar="FILE", help="write the event trace (JSONL)")
    p.add_argument(
        "--tasks-csv",
        default=None,
        metavar="FILE",
        help="write one CSV row per task (arrival, start, end, robot, waiting, outcome)",
    )
    p.add_argument(
        "--robots-csv",
        default=None,
        metavar="FILE",
        help="write one CSV row per robot (distance, energy, charges, faults, utilisation)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="draw the run over time: Q per level, B and D, each robot's battery and status, "
        "cumulative completion",
    )
    p.add_argument(
        "--list", action="store_true", help="list the scenarios (with their load) and allocators"
    )
    p.add_argument(
        "--twin", action="store_true", help="run with a synced digital twin and report its error"
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="watch the plant live in the browser instead (hands over to python -m web_viewer)",
    )
    p.add_argument(
        "--port",
        type=int,
        default=None,
        help="with --view: the port to serve on (default: the viewer's, 8080)",
    )
    p.add_argument(
        "--field-store",
        default=None,
        metavar="DIR|off",
        help="where distance fields of large maps are kept across runs (default: "
        f"${ENV_STORE}, else the user cache directory's gastwin/fields; maps of 65,536 cells "
        "or more); off: compute them",
    )
    return p


def view_argv(args: argparse.Namespace) -> list[str]:
    """The ``python -m web_viewer`` command line that ``--view`` runs: the same scenario
    options, allocator, seed, port and logging options. Raises ScenarioError naming an option
    the live view has no use for."""
    refused = [k for k in ("trace", "tasks_csv", "robots_csv") if getattr(args, k) is not None]
    refused += [k for k in ("json", "list", "twin") if getattr(args, k)]
    if refused:
        raise ScenarioError(
            f"--view: the live view takes the scenario options, --policy, --seed and --port, "
            f"not --{refused[0].replace('_', '-')}"
        )
    argv = [sys.executable, "-m", "web_viewer", "--scenario", args.scenario]
    argv += given_scenario_options(args)
    for key in VIEW_OPTIONS:
        if getattr(args, key) is not None:
            argv += [f"--{key}", str(getattr(args, key))]
    if args.verbose:
        argv.append("-" + "v" * args.verbose)
    if args.quiet:
        argv.append("--quiet")
    return argv


def _hand_over_to_viewer(args: argparse.Namespace) -> int:
    """Replace this process by ``python -m web_viewer`` with the same options (desim does not
    import the viewer: the dependency runs web_viewer -> desim)."""
    try:
        argv = view_argv(args)
    except ScenarioError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    log.info("handing over to %s", shlex.join(argv[1:]))
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)
    return 0  # only when execv is replaced (tests)


def default_policy(scenario: Scenario) -> str:
    """The allocator a run uses when none is asked for: the scenario's own ``policy`` field
    (the shipped scenarios name the best measured one, benchmarks/allocators.md)."""
    return scenario.policy


def run_scenario(
    scenario: Scenario,
    policy_name: str,
    seed: int,
    trace_path: str | None = None,
    twin: bool = False,
    tables: RunTables | None = None,
    plot: str | None = None,
) -> tuple[dict[str, Any], str]:
    """Run one scenario to its horizon; returns (metrics, trace digest). With ``twin``, the
    plant runs with a synced digital twin and ``metrics["twin"]`` holds its errors; ``tables``
    is fed every record of the run (the per-task and per-robot CSVs); ``plot``: a PNG of the
    run over time (:mod:`desim.plot`), written after it."""
    policy = make_policy(policy_name, scenario)
    try:
        recorder = Recorder(keep=True, path=trace_path, allocator=policy_name)
    except OSError as err:
        raise ScenarioError(f"--trace: cannot write '{trace_path}' ({err.strerror})") from None
    if tables is not None:
        recorder.listen(tables.feed)
    policy.reset(seed)
    log.info(
        "running %s (%d robots, %d slots) with %s, seed %d",
        scenario.name,
        scenario.robots.count,
        scenario.horizon.horizon_slots,
        policy_name,
        seed,
    )
    if twin:
        from desim.twin import run_with_twin

        twin_policy = make_policy(policy_name, scenario)
        twin_policy.reset(seed)
        sim, model = run_with_twin(scenario, policy, twin_policy, seed, recorder=recorder)
    else:
        sim = Simulation(scenario, seed=seed, recorder=recorder)
        if plot is not None:
            from desim.plot import plot_run, sample_run

            samples = sample_run(sim, policy)
        else:
            sim.run(policy)
    recorder.close()
    if plot is not None and not twin:
        title = f"{scenario.name}: {policy_name}, seed {seed}, {scenario.robots.count} robots"
        log.info("plot written to %s", plot_run(samples, plot, title))
    metrics = sim.metrics()
    log.info("%d records, %d decisions", recorder.count, metrics["decisions"])
    cache = sim.station.distances
    where = f"the store {cache.store.root}" if cache.store is not None else "no store"
    log.info("distance fields: %d computed, %d loaded (%s)", cache.computed, cache.loaded, where)
    if twin:
        metrics["twin"] = model.report.summary(sim, model.calibrator)
    metrics["policy"] = policy_name
    metrics["offered_load"] = offered_load(scenario, sim.station).rho
    return metrics, recorder.digest()


def _list(width: int | None = None) -> None:
    """The scenarios (robots, rate, load, default allocator) and the allocators, the default
    of the default scenario marked; readable at 80 columns (``width`` for tests)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(width=width) if width else Console()
    table = Table(title="scenarios (rho: offered load)")
    table.add_column("name", no_wrap=True)
    for col in ("robots", "chi /min", "rho", "rho at chi 0.5"):
        table.add_column(col, justify="right")
    table.add_column("allocator", no_wrap=True)
    descriptions = []
    for name in builtin_names():
        sc = load_scenario(name)
        station = build_station(sc)
        heavy = with_overrides(sc, **{"tasks.routine_rate_per_min": 0.5})
        table.add_row(
            name,
            str(sc.robots.count),
            f"{sc.tasks.routine_rate_per_min:g}",
            f"{offered_load(sc, station).rho:.2f}",
            f"{offered_load(heavy, station).rho:.2f}",
            sc.policy,
        )
        descriptions.append((name, sc.description))
    console.print(table)
    for name, text in descriptions:
        console.print(f"[bold]{name}[/bold]: {text}", highlight=False)
    default = default_policy(load_scenario(DEFAULT_SCENARIO))
    ptable = Table(title=f"allocators (--policy; * = default of {DEFAULT_SCENARIO})")
    ptable.add_column("name", no_wrap=True)
    ptable.add_column("description")
    for info in available_policies().values():
        mark = " *" if info.name == default else ""
        ptable.add_row(info.name + mark, info.description)
    console.print(ptable)


def list_data() -> dict[str, Any]:
    """What ``--list`` shows, as data (``--list --json``): the scenarios with their fleet,
    rate, offered load and default allocator, and the allocators with their description."""
    scenarios = []
    for name in builtin_names():
        sc = load_scenario(name)
        station = build_station(sc)
        heavy = with_overrides(sc, **{"tasks.routine_rate_per_min": 0.5})
        scenarios.append(
            {
                "name": name,
                "robots": sc.robots.count,
                "chi_per_min": sc.tasks.routine_rate_per_min,
                "rho": offered_load(sc, station).rho,
                "rho_at_chi_0_5": offered_load(heavy, station).rho,
                "policy": sc.policy,
                "description": sc.description,
            }
        )
    default = default_policy(load_scenario(DEFAULT_SCENARIO))
    allocators = [
        {"name": info.name, "description": info.description, "default": info.name == default}
        for info in available_policies().values()
    ]
    return {"scenarios": scenarios, "allocators": allocators}


def _command(args: argparse.Namespace, **changes: Any) -> str:
    """This run's command line with ``changes`` (option -> value; None drops it): the hints
    after a run repeat the scenario as it was given (a path stays a path)."""
    argv = ["python", "-m", "desim.scenario", "--scenario", args.scenario]
    argv += given_scenario_options(args)
    options = {"policy": args.policy, "seed": args.seed}
    # what changes the run or where it looks: a hint without them is another run
    options["field_store"] = getattr(args, "field_store", None)
    options.update(changes)
    for key, value in options.items():
        if value is not None:
            argv += [f"--{key.replace('_', '-')}", str(value)]
    if getattr(args, "twin", False):
        argv.append("--twin")
    return shlex.join(argv)


def hints(args: argparse.Namespace, policy_name: str) -> list[str]:
    """What to try next: the same run with another allocator, and recorded to a trace."""
    other = "greedy" if policy_name != "greedy" else "random"
    return [
        f"compare: {_command(args, policy=other)}  (see --list for all)",
        f"record:  {_command(args, policy=policy_name, trace='run.jsonl')}",
    ]


def _print_table(
    metrics: dict[str, Any], scenario: Scenario, digest: str, hint_lines: Sequence[str] = ()
) -> None:
    from rich.console import Console

    from desim.report import metric_rows, print_table, twin_rows

    title = (
        f"{scenario.name}: {metrics['policy']}, seed {metrics['seed']}, "
        f"{metrics['robots']} robots, {metrics['horizon_min']:.0f} min, rho {metrics['offered_load']:.2f}"
    )
    print_table(metric_rows(metrics), title)
    if "twin" in metrics:
        print_table(
            twin_rows(metrics["twin"]),
            "digital twin (errors measured before each sync)",
            head=("twin metric", "value"),
        )
    console = Console()
    console.print(f"trace digest {digest[:16]}")
    for line in hint_lines:  # plain text: a path or a --set value is not markup
        console.print(line, markup=False, highlight=False, soft_wrap=True)


def finite_json(value: Any) -> Any:
    """``value`` with every NaN or infinity replaced by None: ``--json`` prints strict JSON
    (an undefined figure, such as a mean over nothing, reads as null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite_json(v) for v in value]
    return value


def _check_outputs(args: argparse.Namespace) -> None:
    if args.seed is not None and args.seed < 0:
        raise ScenarioError(f"--seed: {args.seed} is negative, expected 0 or more")
    if args.port is not None:
        raise ScenarioError("--port: only with --view (the live view's port)")
    if args.plot is not None and args.twin:
        raise ScenarioError("--plot: draws a run without --twin (the plant alone)")
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise ScenarioError(f"--plot: '{args.plot}' is not a .png file name")
    for option, path in (
        ("--tasks-csv", args.tasks_csv),
        ("--robots-csv", args.robots_csv),
        ("--plot", args.plot),
    ):
        if path is not None:
            try:
                check_writable(path, option)
            except ValueError as err:
                raise ScenarioError(str(err)) from None


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.field_store is not None:  # every station this process (and its viewer) builds
        os.environ[ENV_STORE] = args.field_store
    if args.view:
        return _hand_over_to_viewer(args)
    tables = RunTables() if args.tasks_csv or args.robots_csv else None
    try:
        if args.list:
            status("listing the scenarios (each station built for its offered load) ...")
            if args.json:
                print(json.dumps(finite_json(list_data()), sort_keys=True))
            else:
                _list()
            return 0
        _check_outputs(args)
        scenario = scenario_from_args(args)
        policy_name = args.policy or default_policy(scenario)
        seed = scenario.seed if args.seed is None else args.seed
        metrics, digest = run_scenario(
            scenario, policy_name, seed, args.trace, twin=args.twin, tables=tables, plot=args.plot
        )
        if tables is not None:
            for path, rows, fields in (
                (args.tasks_csv, tables.task_rows, TASK_FIELDS),
                (args.robots_csv, tables.robot_rows, ROBOT_FIELDS),
            ):
                if path is not None:
                    write_csv(path, rows(), fields)
                    log.info("wrote %s", path)
    except (ScenarioError, PolicyError, MapFormatError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an unwritable output file, an unreadable station file
        print(f"error: {err.filename or 'file'}: {err.strerror or err}", file=sys.stderr)
        return 2
    if args.json:
        metrics["digest"] = digest
        print(json.dumps(finite_json(metrics), sort_keys=True, allow_nan=False))
    else:
        _print_table(metrics, scenario, digest, hints(args, policy_name))
    return 0
