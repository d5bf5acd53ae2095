"""What the trainers' runs share: their common fields, output folder, scenario and env specs.

:class:`agents.ppo.Args` and :class:`agents.dqn.Args` take the fields of
:data:`SHARED_FIELDS` (one help text and range each); the helpers here read a run through the
:class:`RunArgs` protocol, the fields both have, so neither trainer's ``Args`` is reached into
by name and default.
"""

from __future__ import annotations

from typing import Any, Protocol

from agents.options import option
from agents.params import CHARGE_BELOW_FRAC
from agents.set_obs import MAX_ROBOTS
from agents.variants import HEAVY_RANGE
from agents.vec import EnvSpec
from desim.scenario import Scenario, load_scenario, with_overrides, with_run_options

__all__ = [
    "SHARED_FIELDS",
    "RunArgs",
    "default_out",
    "run_env_specs",
    "shared",
    "training_scenario",
]


class RunArgs(Protocol):
    """The fields of a training run that both trainers' ``Args`` have."""

    algo: str
    scenario: str
    seed: int
    horizon_slots: int | None
    rate: float | None
    robots: int | None
    overrides: dict[str, Any]
    work_conserving: bool
    charge_below_frac: float | None


#: the fields both trainers' ``Args`` have (:class:`agents.dqn.Args` takes them from here):
#: their one help text and range each, given to :func:`agents.options.option`
SHARED_FIELDS: dict[str, dict[str, Any]] = {
    "scenario": {"default": "gas_station", "help": "scenario: built-in name or TOML path"},
    "seed": {"default": 0, "help": "training seed", "low": 0},
    "horizon_slots": {"help": "training episode length T in slots", "none": "the scenario's"},
    "rate": {"help": "routine task rate chi (1/min)", "none": "the scenario's"},
    "robots": {"help": "fleet size M", "none": "the scenario's"},
    "overrides": {
        "factory": dict,
        "help": "a scenario field to train with, e.g. lyapunov.v=10 (repeatable; JSON values)",
        "flag": "set",
    },
    "work_conserving": {"default": True, "help": 'no "wait" while a task is valid (agents.env)'},
    "charge_below_frac": {
        "default": CHARGE_BELOW_FRAC,
        "help": 'no "charge" at this battery fraction or more (none: no such rule)',
        "low": 0.0,
        "high": 1.0,
    },
    "out": {"help": "output folder", "none": "runs/<algo>-<scenario>-s<seed>", "metavar": "DIR"},
}


def shared(name: str) -> Any:
    """The field ``name`` of :data:`SHARED_FIELDS` (a None default where none is given)."""
    spec = dict(SHARED_FIELDS[name])
    if "factory" not in spec:
        spec.setdefault("default", None)
    return option(**spec)


def default_out(args: RunArgs) -> str:
    """The output folder of a run whose ``out`` is not given (PPO and DQN ``Args``)."""
    return f"runs/{args.algo}-{args.scenario}-s{args.seed}"


def training_scenario(args: RunArgs) -> Scenario:
    """The scenario a run trains on: ``args.scenario`` with its ``overrides``, horizon, fleet
    size and task rate."""
    return with_run_options(
        with_overrides(load_scenario(args.scenario), **args.overrides),
        horizon_slots=args.horizon_slots,
        robots=args.robots,
        rate=args.rate,
    )


def run_env_specs(
    args: RunArgs,
    plant: str,
    reward: str,
    count: int,
    *,
    obs: str = "slot",
    max_robots: int = MAX_ROBOTS,
    randomise: bool = False,
) -> list[EnvSpec]:
    """``count`` identical env specs of a run (``obs``, ``max_robots``, ``randomise``: the
    observation of PPO's ``net``, its robot rows and per-episode variants, never on the twin)."""
    spec = EnvSpec(
        training_scenario(args),
        plant,
        reward,
        args.work_conserving,
        args.charge_below_frac,
        obs=obs,
        max_robots=max_robots,
        randomise=HEAVY_RANGE if randomise and plant != "twin" else None,
    )
    return [spec] * count
