"""``python -m desim.scenario``: run a scenario with an allocator and print its metrics.

With no argument it runs the built-in ``gas_station`` scenario with the best shipped
allocator. Bad input (unknown scenario, field or policy, out-of-range value, unreadable map,
unreachable point) prints one line ``error: ...`` naming the field or file and exits 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from desim.errors import PolicyError, ScenarioError
from desim.load import offered_load
from desim.metrics import METRIC_LABELS
from desim.policy import available_policies, make_policy
from desim.scenario import Scenario, builtin_names, load_scenario, with_overrides, with_run_options
from desim.sim import Simulation
from desim.station import build_station
from desim.trace import Recorder
from planning import MapFormatError

__all__ = ["default_policy", "main", "run_scenario"]

DEFAULT_SCENARIO = "gas_station"
#: Preference order for the default allocator, best measured first (benchmarks/allocators.md
#: and docs/results/): the first one that is registered and can be built wins.
BEST_SHIPPED = ("routing", "greedy")


class CommandParser(argparse.ArgumentParser):
    """The argparse parser of every command: an error is one line ``error: ...`` on stderr and
    exit status 2, like every other bad input."""

    def error(self, message: str) -> NoReturn:
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    p = CommandParser(prog="python -m desim.scenario", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in name or TOML path")
    p.add_argument("--policy", default=None, help="allocator name (default: best shipped)")
    p.add_argument("--seed", type=int, default=None, help="run seed (default: the scenario's)")
    p.add_argument("--horizon-slots", type=int, default=None, help="number of slots T")
    p.add_argument("--robots", type=int, default=None, help="number of robots M")
    p.add_argument("--rate", type=float, default=None, help="routine task rate chi (1/min)")
    p.add_argument("--trace", default=None, help="write the event trace (JSONL) to this file")
    p.add_argument("--json", action="store_true", help="print one JSON object of metrics")
    p.add_argument("--list", action="store_true", help="list scenarios (with load) and policies")
    p.add_argument(
        "--twin", action="store_true", help="run with a synced digital twin and report its error"
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="watch the plant live in the browser instead (hands over to python -m web_viewer)",
    )
    return p


def _hand_over_to_viewer(args: argparse.Namespace) -> int:
    """Replace this process by ``python -m web_viewer`` with the same scenario, policy and
    seed (desim does not import the viewer: the dependency runs web_viewer -> desim)."""
    extra = [f"--{k.replace('_', '-')}" for k in ("horizon_slots", "robots", "rate", "trace")
             if getattr(args, k) is not None]  # fmt: skip
    extra += [f"--{k}" for k in ("json", "list", "twin") if getattr(args, k)]
    if extra:
        print(
            f"error: --view takes --scenario, --policy and --seed only, not {extra[0]}",
            file=sys.stderr,
        )
        return 2
    argv = [sys.executable, "-m", "web_viewer", "--scenario", args.scenario]
    if args.policy is not None:
        argv += ["--policy", args.policy]
    if args.seed is not None:
        argv += ["--seed", str(args.seed)]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)
    return 0  # only when execv is replaced (tests)


def default_policy(scenario: Scenario) -> str:
    """The best shipped allocator that can be built for ``scenario`` (a learned one needs its
    checkpoint), else the scenario's own default."""
    names = available_policies()
    for name in BEST_SHIPPED:
        if name in names:
            try:
                make_policy(name, scenario)
            except PolicyError:
                continue
            return name
    return scenario.policy


def _apply_overrides(scenario: Scenario, args: argparse.Namespace) -> Scenario:
    return with_run_options(
        scenario, horizon_slots=args.horizon_slots, robots=args.robots, rate=args.rate
    )


def run_scenario(
    scenario: Scenario,
    policy_name: str,
    seed: int,
    trace_path: str | None = None,
    twin: bool = False,
) -> tuple[dict[str, Any], str]:
    """Run one scenario to its horizon; returns (metrics, trace digest). With ``twin``, the
    plant runs with a synced digital twin and ``metrics["twin"]`` holds its errors."""
    policy = make_policy(policy_name, scenario)
    try:
        recorder = Recorder(keep=True, path=trace_path, allocator=policy_name)
    except OSError as err:
        raise ScenarioError(f"--trace: cannot write '{trace_path}' ({err.strerror})") from None
    policy.reset(seed)
    if twin:
        from desim.twin import run_with_twin

        twin_policy = make_policy(policy_name, scenario)
        twin_policy.reset(seed)
        sim, model = run_with_twin(scenario, policy, twin_policy, seed, recorder=recorder)
    else:
        sim = Simulation(scenario, seed=seed, recorder=recorder)
        sim.run(policy)
    recorder.close()
    metrics = sim.metrics()
    if twin:
        metrics["twin"] = model.report.summary(sim, model.calibrator)
    metrics["policy"] = policy_name
    metrics["offered_load"] = offered_load(scenario, sim.station).rho
    return metrics, recorder.digest()


def _list() -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title="scenarios")
    table.add_column("name", no_wrap=True)
    for col in ("robots", "chi (1/min)", "rho at chi", "rho at chi=0.5"):
        table.add_column(col, justify="right")
    table.add_column("description")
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
            sc.description,
        )
    console.print(table)
    ptable = Table(title="policies")
    ptable.add_column("name", no_wrap=True)
    ptable.add_column("description")
    for info in available_policies().values():
        ptable.add_row(info.name, info.description)
    console.print(ptable)


def _print_table(metrics: dict[str, Any], scenario: Scenario, digest: str) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    title = (
        f"{scenario.name}: {metrics['policy']}, seed {metrics['seed']}, "
        f"{metrics['robots']} robots, {metrics['horizon_min']:.0f} min, rho {metrics['offered_load']:.2f}"
    )
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, label in METRIC_LABELS.items():
        value = metrics[key]
        table.add_row(label, f"{value:.2f}" if isinstance(value, float) else str(value))
    queues = " / ".join(f"{q:.2f}" for q in metrics["mean_queue"])
    table.add_row("mean Q_1..Q_K", queues)
    console.print(table)
    if "twin" in metrics:
        ttable = Table(title="digital twin (errors measured before each sync)")
        ttable.add_column("twin metric")
        ttable.add_column("value", justify="right")
        for key, value in metrics["twin"].items():
            ttable.add_row(key, f"{value:.3f}" if isinstance(value, float) else str(value))
        console.print(ttable)
    console.print(f"trace digest {digest[:16]}")
    console.print("compare: python -m desim.scenario --policy random  (see --list for all)")
    console.print(f"record:  python -m desim.scenario --scenario {scenario.name} --trace run.jsonl")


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


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.view:
        return _hand_over_to_viewer(args)
    try:
        if args.list:
            _list()
            return 0
        scenario = _apply_overrides(load_scenario(args.scenario), args)
        policy_name = args.policy or default_policy(scenario)
        seed = scenario.seed if args.seed is None else args.seed
        if seed < 0:
            raise ScenarioError(f"--seed: {seed} is negative, expected 0 or more")
        metrics, digest = run_scenario(scenario, policy_name, seed, args.trace, twin=args.twin)
    except (ScenarioError, PolicyError, MapFormatError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # an unwritable --trace file, an unreadable station file
        print(f"error: {err.filename or 'file'}: {err.strerror or err}", file=sys.stderr)
        return 2
    if args.json:
        metrics["digest"] = digest
        print(json.dumps(finite_json(metrics), sort_keys=True, allow_nan=False))
    else:
        _print_table(metrics, scenario, digest)
    return 0
