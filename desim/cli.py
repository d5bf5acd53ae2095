"""``python -m desim.scenario``: run a scenario with an allocator and print its metrics.

With no argument it runs the built-in ``gas_station`` scenario with its default allocator
(the scenario's ``policy`` field; the shipped scenarios name the best measured one,
``nearest``, docs/results/default_allocator.md). Bad input (unknown scenario, field or
policy, out-of-range value, unreadable map, unreachable point) prints one line ``error: ...`` naming the field or file and exits 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import os
import shlex
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from desim.errors import PolicyError, ScenarioError
from desim.export import ROBOT_FIELDS, TASK_FIELDS, RunTables, check_writable, write_csv
from desim.metrics import RunMetrics
from desim.offered_load import offered_load
from desim.options import (
    DEFAULT_SCENARIO,
    CommandParser,
    add_policy_set_option,
    add_scenario_options,
    given_scenario_options,
    parse_sets,
    policy_sets_from_args,
    scenario_from_args,
    status,
)
from desim.policy import available_policies, make_policy, policy_changes, policy_label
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
    "ScenarioRun",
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
    add_policy_set_option(p)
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
    p.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="draw the run over time: Q per level, B and D, each robot's battery and status, "
        "cumulative completion",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object of metrics (with --list: the scenarios and allocators)",
    )
    p.add_argument(
        "--list",
        action="store_true",
        help="list the scenarios (with their load) and allocators (with --json: their parameters)",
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
            f"--view: the live view takes the scenario options, --policy, --policy-set, --seed "
            f"and --port, "
            f"not --{refused[0].replace('_', '-')}"
        )
    argv = [sys.executable, "-m", "web_viewer", "--scenario", args.scenario]
    argv += given_scenario_options(args)
    for key in VIEW_OPTIONS:
        if getattr(args, key) is not None:
            argv += [f"--{key}", str(getattr(args, key))]
    for item in args.policy_set:
        argv += ["--policy-set", item]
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
    (the shipped scenarios name the best measured one, docs/results/default_allocator.md)."""
    return scenario.policy


@dataclass(frozen=True)
class ScenarioRun:
    """What one run of the command gives: its metrics, allocator, offered load and digest,
    and the twin's errors when it ran with one."""

    metrics: RunMetrics
    policy: str
    offered_load: float
    digest: str
    twin: dict[str, Any] | None = None
    policy_params: dict[str, Any] = field(default_factory=dict)  # the --policy-set changes
    checkpoint: dict[str, Any] | None = None  # a learned allocator's file and what it was for

    def as_row(self) -> dict[str, Any]:
        """The ``--json`` object: the metrics' row with ``policy``, ``offered_load``,
        ``digest``, with a twin ``twin``, with ``--policy-set`` ``policy_params`` and with a
        learned allocator ``checkpoint``."""
        row = self.metrics.as_row()
        if self.twin is not None:
            row["twin"] = self.twin
        if self.policy_params:
            row["policy_params"] = dict(self.policy_params)
        if self.checkpoint is not None:
            row["checkpoint"] = self.checkpoint
        row["policy"] = self.policy
        row["offered_load"] = self.offered_load
        row["digest"] = self.digest
        return row


def run_scenario(
    scenario: Scenario,
    policy_name: str,
    seed: int,
    trace_path: str | None = None,
    twin: bool = False,
    tables: RunTables | None = None,
    policy_params: Mapping[str, Any] | None = None,
    plot: str | None = None,
) -> ScenarioRun:
    """Run one scenario to its horizon. With ``twin``, the plant runs with a synced digital
    twin and the result's ``twin`` holds its errors; ``tables`` is fed every record of the run
    (the per-task and per-robot CSVs); ``policy_params`` change the allocator's parameters
    (its trace's ``run_start`` names them beside the allocator); ``plot``: a PNG of the run
    over time (:mod:`desim.plot`), written after it."""
    changes = policy_changes(policy_name, policy_params or {})
    policy = make_policy(policy_name, scenario, **changes)
    label = policy_label(policy_name, changes)
    try:
        recorder = Recorder(keep=True, path=trace_path, allocator=label)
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
        label,
        seed,
    )
    if twin:
        from desim.twin import run_with_twin

        twin_policy = make_policy(policy_name, scenario, **changes)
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
    log.info("%d records, %d decisions", recorder.count, metrics.decisions)
    cache = sim.station.distances
    where = f"the store {cache.store.root}" if cache.store is not None else "no store"
    log.info("distance fields: %d computed, %d loaded (%s)", cache.computed, cache.loaded, where)
    about = getattr(policy, "checkpoint_info", None)  # a learned allocator's file (agents)
    return ScenarioRun(
        metrics=metrics,
        policy=policy_name,
        offered_load=offered_load(scenario, sim.station).rho,
        digest=recorder.digest(),
        twin=model.report.summary(sim, model.calibrator) if twin else None,
        policy_params=changes,
        checkpoint=about if isinstance(about, dict) else None,
    )


@dataclass(frozen=True)
class ScenarioListing:
    """One built-in scenario as ``--list`` shows it (rho: the offered load)."""

    name: str
    robots: int
    routine_rate_per_min: float
    rho: float
    rho_at_chi_half: float  # the load at chi = 0.5 per minute
    policy: str
    description: str


def scenario_listing() -> list[ScenarioListing]:
    """The built-in scenarios with their offered load, in name order."""
    out = []
    for name in builtin_names():
        sc = load_scenario(name)
        station = build_station(sc)
        heavy = with_overrides(sc, **{"tasks.routine_rate_per_min": 0.5})
        out.append(
            ScenarioListing(
                name,
                sc.robots.count,
                sc.tasks.routine_rate_per_min,
                offered_load(sc, station).rho,
                offered_load(heavy, station).rho,
                sc.policy,
                sc.description,
            )
        )
    return out


def _list(width: int | None = None, as_json: bool = False) -> None:
    """The scenarios (robots, rate, load, default allocator) and the allocators, the default
    of the default scenario marked; readable at 80 columns (``width`` for tests). With
    ``as_json``, one JSON object: the scenarios and each allocator's parameters."""
    scenarios = scenario_listing()
    default = default_policy(load_scenario(DEFAULT_SCENARIO))
    policies = available_policies()
    if as_json:
        print(
            json.dumps(
                {
                    "scenarios": [dataclasses.asdict(s) for s in scenarios],
                    "allocators": [
                        {
                            "name": info.name,
                            "description": info.description,
                            "parameters": info.parameters(),
                            "default": info.name == default,
                        }
                        for info in policies.values()
                    ],
                },
                sort_keys=True,
            )
        )
        return
    from rich.console import Console
    from rich.table import Table

    console = Console(width=width) if width else Console()
    table = Table(title="scenarios (rho: offered load)")
    table.add_column("name", no_wrap=True)
    for col in ("robots", "chi /min", "rho", "rho at chi 0.5"):
        table.add_column(col, justify="right")
    table.add_column("allocator", no_wrap=True)
    for s in scenarios:
        table.add_row(
            s.name,
            str(s.robots),
            f"{s.routine_rate_per_min:g}",
            f"{s.rho:.2f}",
            f"{s.rho_at_chi_half:.2f}",
            s.policy,
        )
    console.print(table)
    for s in scenarios:
        console.print(f"[bold]{s.name}[/bold]: {s.description}", highlight=False)
    ptable = Table(title=f"allocators (--policy; * = default of {DEFAULT_SCENARIO})")
    ptable.add_column("name", no_wrap=True)
    ptable.add_column("description")
    for info in policies.values():
        mark = " *" if info.name == default else ""
        ptable.add_row(info.name + mark, info.description)
    console.print(ptable)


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


def _print_table(run: ScenarioRun, scenario: Scenario, hint_lines: Sequence[str] = ()) -> None:
    from rich.console import Console

    from desim.report import metric_rows, print_table, twin_rows

    m = run.metrics
    title = (
        f"{scenario.name}: {run.policy}, seed {m.seed}, "
        f"{m.robots} robots, {m.horizon_min:.0f} min, rho {run.offered_load:.2f}"
    )
    print_table(metric_rows(m.as_row()), title)
    if run.twin is not None:
        print_table(
            twin_rows(run.twin),
            "digital twin (errors measured before each sync)",
            head=("twin metric", "value"),
        )
    console = Console()
    console.print(f"trace digest {run.digest[:16]}")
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
    """``python -m desim.scenario``: one run, its metrics table (or JSON); 2 on bad input."""
    args = _parser().parse_args(argv)
    if args.field_store is not None:  # every station this process (and its viewer) builds
        os.environ[ENV_STORE] = args.field_store
    if args.view:
        return _hand_over_to_viewer(args)
    tables = RunTables() if args.tasks_csv or args.robots_csv else None
    try:
        if args.list:
            status("listing the scenarios (each station built for its offered load) ...")
            _list(as_json=args.json)
            return 0
        _check_outputs(args)
        scenario = scenario_from_args(args)
        policy_name = args.policy or default_policy(scenario)
        seed = scenario.seed if args.seed is None else args.seed
        run = run_scenario(
            scenario,
            policy_name,
            seed,
            args.trace,
            twin=args.twin,
            tables=tables,
            policy_params=policy_sets_from_args(args),
            plot=args.plot,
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
        print(json.dumps(finite_json(run.as_row()), sort_keys=True, allow_nan=False))
    else:
        _print_table(run, scenario, hints(args, policy_name))
    return 0
