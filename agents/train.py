"""Train a learned allocator: the library's :func:`train` and ``python -m agents.train``.

    python -m agents.train --scenario gas_station --algo dtppo --total-steps 60000 --seed 0 --out runs/dtppo

``algo``: dtppo (Ly+DTPPO), dtppo-noly, drl (PPO variants, :mod:`agents.ppo`), dqn, ddqn
(:mod:`agents.dqn`). Each trainer's ``Args`` dataclass is the one source of its training
arguments: :func:`train` takes one, and the command line's flags are generated from its fields
(:mod:`agents.options`), each with its help, default and range, so every field is reachable
and a flag not given keeps the dataclass default. The command line prints the path of the
final checkpoint and the training time, and says when the step count is rounded.
"""

from __future__ import annotations

import dataclasses
import logging
import sys
from collections.abc import Sequence
from typing import Any

from agents import dqn, ppo
from agents.options import ArgsError, UsageError, add_flags, flag_of, parse_into, parse_sets
from desim.cli import CommandParser
from desim.errors import PolicyError, ScenarioError

__all__ = [
    "ALGOS",
    "DQN_ALGOS",
    "PPO_ALGOS",
    "UsageError",
    "args_class",
    "main",
    "parse_args",
    "parse_sets",
    "train",
    "train_args",
]

PPO_ALGOS = tuple(ppo.ALGOS)
DQN_ALGOS = ("dqn", "ddqn")
ALGOS = PPO_ALGOS + DQN_ALGOS
TrainArgs = ppo.Args | dqn.Args


def args_class(algo: str) -> type[ppo.Args] | type[dqn.Args]:
    """The ``Args`` dataclass of the trainer of ``algo``."""
    if algo in PPO_ALGOS:
        return ppo.Args
    if algo in DQN_ALGOS:
        return dqn.Args
    raise ArgsError("algo", f"{algo!r}: must be one of {', '.join(ALGOS)}")


def train_args(algo: str, **fields: Any) -> TrainArgs:
    """The ``Args`` of ``algo``'s trainer with ``algo`` set and ``fields`` given (checked)."""
    return args_class(algo)(algo=algo, **fields)


def train(algo: str, args: TrainArgs | None = None) -> ppo.TrainResult:
    """Train ``algo`` with ``args``, its trainer's ``Args`` (default: that dataclass's
    defaults); writes checkpoints and ``log.csv`` under ``args.resolved().out``."""
    cls = args_class(algo)
    if args is None:
        args = cls(algo=algo)
    if not isinstance(args, cls):
        raise TypeError(f"algo {algo!r} trains with {cls.__module__}.Args, not {type(args)!r}")
    if args.algo != algo:
        raise ArgsError("algo", f"{algo!r} given to train, but its args say {args.algo!r}")
    if isinstance(args, ppo.Args):
        return ppo.train(args)
    return dqn.train(args)


def _parser(cls: type) -> CommandParser:
    family = "PPO" if cls is ppo.Args else "DQN"
    other = "dqn" if cls is ppo.Args else "dtppo"
    p = CommandParser(
        prog="python -m agents.train",
        usage="%(prog)s [--algo ALGO] [FLAG ...]",
        description="Train a learned allocator and write its checkpoint. Every field of the "
        "trainer's Args is a flag; a flag not given keeps its default.",
        epilog=f"These are the flags of the {family} trainer ({cls.__module__}.Args); "
        f"--algo {other} --help lists the other trainer's.",
    )
    p.add_argument(
        "--algo",
        default="dtppo",
        metavar="ALGO",
        help="what to train: PPO variants "
        f"{', '.join(PPO_ALGOS)} (agents.ppo), {', '.join(DQN_ALGOS)} (agents.dqn) "
        "(default: dtppo)",
    )
    add_flags(p, cls, skip=("algo",))
    return p


def _foreign_flag(argv: Sequence[str], cls: type) -> str | None:
    """The first flag of ``argv`` that only the other trainer has, and whose it is."""
    mine = {flag_of(f) for f in dataclasses.fields(cls)}
    for other, family in ((ppo.Args, "PPO"), (dqn.Args, "DQN")):
        if other is cls:
            continue
        theirs = {flag_of(f) for f in dataclasses.fields(other)} - mine
        theirs |= {"--no-" + f[2:] for f in theirs}
        for token in argv:
            if token.split("=", 1)[0] in theirs:
                return f"{token.split('=', 1)[0]}: {family} algos only"
    return None


def parse_args(argv: Sequence[str]) -> TrainArgs:
    """The ``Args`` that ``python -m agents.train ARGV`` trains with (the flags of ``--algo``'s
    trainer; those not given keep the dataclass defaults); raises :class:`UsageError` naming
    the flag, and exits like argparse for ``--help`` or a flag no trainer has."""
    argv = list(argv)
    pre = CommandParser(prog="python -m agents.train", add_help=False)
    pre.add_argument("--algo", default="dtppo")
    algo = pre.parse_known_args(argv)[0].algo
    try:
        cls = args_class(algo)
    except ArgsError as err:
        raise UsageError(f"--{err}") from None
    foreign = _foreign_flag(argv, cls)
    if foreign is not None:
        raise UsageError(foreign)
    return parse_into(_parser(cls), cls, argv)  # --algo among the fields


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: the process's); the exit status."""
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.progress and not logging.getLogger("agents").isEnabledFor(logging.WARNING):
        args = dataclasses.replace(args, progress=False)  # --quiet: no progress bar either
    if args.planned_steps != args.total_steps:
        print(
            f"note: --total-steps {args.total_steps} trains {args.planned_steps} steps: "
            f"{args.rounding()}",
            file=sys.stderr,
        )
    try:
        result = train(args.algo, args)
    except (ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"checkpoint {result.checkpoint}")
    print(
        f"steps {result.global_step} in {result.seconds:.1f} s ({result.global_step / result.seconds:.0f} steps/s)"
    )
    print(f"log {result.log_csv}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
