"""``python -m agents.train``: train a learned allocator and write its checkpoint.

    python -m agents.train --scenario gas_station --algo dtppo --total-steps 60000 --seed 0 --out runs/dtppo

``--algo``: dtppo (Ly+DTPPO), dtppo-noly, drl (PPO variants, :mod:`agents.ppo`), dqn, ddqn
(:mod:`agents.dqn`). Prints the path of the final checkpoint and the training time.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from typing import Any

from desim.cli import CommandParser
from desim.errors import PolicyError, ScenarioError

PPO_ALGOS = ("dtppo", "dtppo-noly", "drl")
DQN_ALGOS = ("dqn", "ddqn")


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """['lyapunov.v=10', 'tasks.preempt=true'] -> {'lyapunov.v': 10, 'tasks.preempt': True}."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"'{item}' is not FIELD=VALUE")
        try:
            out[key.strip()] = json.loads(text)
        except ValueError:
            out[key.strip()] = text  # a bare string
    return out


def main(argv: Sequence[str] | None = None) -> int:
    p = CommandParser(prog="python -m agents.train", description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="gas_station")
    p.add_argument("--algo", choices=PPO_ALGOS + DQN_ALGOS, default="dtppo")
    p.add_argument("--total-steps", type=int, default=None, help="physical environment steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", default=None, help="output folder (default runs/<algo>-<scenario>-s<seed>)"
    )
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--horizon-slots", type=int, default=None, help="training episode length T")
    p.add_argument("--rate", type=float, default=None, help="routine task rate chi (1/min)")
    p.add_argument("--robots", type=int, default=None, help="fleet size M")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a scenario field to train with, e.g. lyapunov.v=10 (repeatable; JSON values)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=0,
        help="worker processes stepping the envs (PPO algos; 0: in this process)",
    )
    p.add_argument(
        "--net", choices=("slot", "set"), default=None, help="PPO network (default slot)"
    )
    p.add_argument("--max-robots", type=int, default=None, help="set net: robot rows")
    p.add_argument(
        "--init", default=None, help="start from this checkpoint's weights (imitation warm start)"
    )
    p.add_argument(
        "--critic-warmup", type=int, default=None, help="iterations with the actor frozen"
    )
    p.add_argument(
        "--randomise",
        action="store_true",
        help="draw chi, service times and M per episode (agents.variants.HEAVY_RANGE)",
    )
    p.add_argument(
        "--reward-norm", action="store_true", help="scale rewards by the running return std"
    )
    p.add_argument("--lr-actor", type=float, default=None)
    p.add_argument("--lr-critic", type=float, default=None)
    p.add_argument("--device", default="cpu", help="torch device (only the CPU is used here)")
    p.add_argument("--resume", default=None, help="checkpoint to resume from")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    out = args.out or f"runs/{args.algo}-{args.scenario}-s{args.seed}"
    common = {
        "scenario": args.scenario,
        "algo": args.algo,
        "seed": args.seed,
        "out": out,
        "device": args.device,
        "resume": args.resume,
        "progress": not args.no_progress,
        "horizon_slots": args.horizon_slots,
        "rate": args.rate,
        "robots": args.robots,
    }
    if args.total_steps is not None:
        common["total_steps"] = args.total_steps
    if args.num_envs is not None:
        common["num_envs"] = args.num_envs
    try:
        common["overrides"] = parse_sets(args.set)
    except ValueError as err:
        print(f"error: --set: {err}", file=sys.stderr)
        return 2
    if args.workers < 0:
        print(f"error: --workers: {args.workers} is negative", file=sys.stderr)
        return 2
    if args.workers and args.algo in PPO_ALGOS:
        common["workers"] = args.workers
    ppo_only = {
        "net": args.net,
        "max_robots": args.max_robots,
        "init": args.init,
        "critic_warmup": args.critic_warmup,
        "randomise": args.randomise or None,
        "reward_norm": args.reward_norm or None,
        "lr_actor": args.lr_actor,
        "lr_critic": args.lr_critic,
    }
    given = {k: v for k, v in ppo_only.items() if v is not None}
    if given and args.algo not in PPO_ALGOS:
        print(f"error: --{next(iter(given)).replace('_', '-')}: PPO algos only", file=sys.stderr)
        return 2
    common.update(given)
    try:
        if args.algo in PPO_ALGOS:
            from agents.ppo import Args, train
        else:
            from agents.dqn import Args, train  # type: ignore[assignment]
        result = train(Args(**common))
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
