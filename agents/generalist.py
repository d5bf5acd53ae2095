"""The generalist checkpoint: one set network for any fleet size, station, load and horizon.

``python -m agents.generalist --out runs/generalist`` trains the actor of the set network
(:class:`agents.set_net.SetScorer`) by DAgger imitation (as :mod:`agents.imitation`) on a
*distribution of conditions* rather than one episode shape, and writes a checkpoint that
``--policy dtppo`` runs on every scenario without a checkpoint of its own
(:func:`agents.shipped.shipped_checkpoint`):

- **any fleet size**: the network has no robot cap. Its weights do not depend on the number
  of robot or task rows (per-row embeddings, attention with absent rows masked, a pointer
  over task tokens), so the checkpoint is marked ``general`` and the policy builds the
  observation layout of the scenario it runs on (M robot rows, the scenario's candidate
  slots). Training pads the rows only within a batch (to ``pad_robots`` x ``pad_slots``);
  episodes draw M from 2-12.
- **any horizon**: episodes start from *warm* plant states: each runs a random
  ``warm_slots`` of simulated time first (the queue, the batteries and the robots mid-shift:
  a running plant at a random instant), and only the decisions after it are recorded. The
  observation is ``time_free`` (no time-remaining feature), and the teacher has no horizon
  of its own, so there is no end-of-episode habit to learn (the shipped heavy dtppo learned
  to top up its battery, 19.8 charges in 10 h against nearest's 9.4).
- **any station**: the families of :data:`FAMILIES`: the shipped ``gas_station_heavy`` and
  ``pathfinding_heavy`` stations (their inspection points redrawn per station seed on the
  map-based one), ``gas_station`` (its own services and battery), three MovingAI maps of
  different kinds (``tests/data/movingai``: den520d, warehouse-10-20-10-2-1,
  random-32-32-10) and yards drawn by ``tools/make_scale.py``'s generator at 96 x 96 m
  from training seeds. Held out (never trained on): ``gas_station_complex``, ``yard256``,
  ``yard512`` and every other MovingAI map.
- **any load**: chi scaled per robot from light (0.2 x the heavy regime's rate per robot)
  to far past saturation (2.2 x), service times x 0.7-1.4, battery capacity x 0.6-1.5,
  candidate slots 8, 16 or 24.

The teacher labels every recorded decision: ``cluster`` (the default,
:class:`ClusterTeacher`: nearest with a one-step look-ahead in space), ``nearest`` (the
strongest simple rule) or ``lookahead`` (the twin look-ahead over nearest, :class:`agents.lookahead.LookaheadPolicy`:
nearest's top 2 actions scored by drift-plus-penalty rollouts in sampled twin futures).
In DAgger rounds after the first, the student drives the warm-up and half of the recorded
decisions (``beta``), so it also learns from the states its own choices lead to.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from agents.callbacks import (
    CallbackList,
    CsvLog,
    Iteration,
    ProgressLines,
    SaveCheckpoint,
    append_log,
)
from agents.env import effective_mask
from agents.imitation import fit
from agents.options import UsageError, add_flags, check_fields, option, parse_into
from agents.params import CHARGE_BELOW_FRAC
from agents.ppo import ActorCritic, checkpoint_dict, masked_logits
from agents.rules import SpatialRule
from agents.set_obs import SetLayout, SetObserver
from desim.errors import PolicyError, ScenarioError
from desim.metrics import MetricsFold
from desim.policy import Policy, make_policy, parse_policy_sets
from desim.scenario import Scenario, load_scenario, with_overrides
from desim.sim import Simulation
from desim.station import StationMap, build_station
from desim.trace import Recorder

if TYPE_CHECKING:
    pass

__all__ = [
    "FAMILIES",
    "GeneralistArgs",
    "collect_episode",
    "pad_sample",
    "sample_variant",
    "train_generalist",
]

REPO = FsPath(__file__).resolve().parents[1]
MOVINGAI = REPO / "tests" / "data" / "movingai"
#: the station families trained on, with their sampling weights
FAMILIES: tuple[tuple[str, float], ...] = (
    ("gas_station_heavy", 0.28),
    ("pathfinding_heavy", 0.2),
    ("gas_station", 0.08),
    ("movingai:den520d.map", 0.1),
    ("movingai:warehouse-10-20-10-2-1.map", 0.12),
    ("movingai:random-32-32-10.map", 0.1),
    ("yard", 0.12),
)
#: the heavy regime's routine rate per robot (gas_station_heavy: 1.8 / min for 4 robots)
HEAVY_RATE_PER_ROBOT = 0.45
STATION_SEEDS = 4  # point draws (or generated yards) per family
_YARD_SEED0 = 7100  # training yards: make_scale's generator from seeds 7100-7103


@dataclass
class GeneralistArgs:
    """One generalist training run (see the module docstring)."""

    teacher: str = option(
        "cluster",
        'a registered policy (NAME or NAME:KEY=VALUE,...), "cluster" (ClusterTeacher) or '
        '"lookahead" over nearest',
    )
    episodes: int = option(24, "episodes per DAgger round", low=1)
    rounds: int = option(2, "DAgger rounds (round 0: the teacher acts)", low=1)
    beta: float = option(0.5, "round i: the teacher acts with probability beta ** i", low=0.0)
    warm_slots: int = option(600, "warm-up: up to this many slots before recording", low=0)
    record_slots: int = option(120, "slots recorded per episode after the warm-up", low=1)
    robots_min: int = option(2, "fleet sizes drawn from robots_min..robots_max", low=1)
    robots_max: int = option(12, "fleet sizes drawn from robots_min..robots_max", low=1)
    seed: int = option(1, "seed of the episodes and the fit", low=0)
    d_model: int = option(32, "set net: token width", low=4, multiple_of=4)
    layers: int = option(2, "set net: encoder layers", low=1, high=16)
    epochs: int = option(6, "passes over the data after each round", low=1)
    lr: float = option(1e-3, "learning rate (Adam)", low=0.0)
    batch_size: int = option(256, "samples per gradient step", low=1)
    pad_robots: int = option(12, "robot rows of a training batch (>= robots_max)", low=1)
    pad_slots: int = option(24, "task rows of a training batch", low=1)
    work_conserving: bool = option(True, "the action rule (agents.env): no wait beside work")
    charge_below_frac: float = option(
        CHARGE_BELOW_FRAC,
        "the action rule: no charge beside work at this battery fraction or more",
        low=0.0,
    )
    init: str = option("", "start from this generalist checkpoint's actor", metavar="CHECKPOINT")
    algo: str = option("dtppo", "recorded: the policy name the checkpoint is for")
    scenario: str = option("general", "recorded: what it was trained on")
    out: str = option("runs/generalist", "output folder", metavar="DIR")

    def __post_init__(self) -> None:
        check_fields(self)
        if self.pad_robots < self.robots_max:
            raise ValueError(f"pad_robots: {self.pad_robots} is below robots_max")


# ---------------------------------------------------------------------- the distribution
_STATIONS: dict[tuple[str, int], tuple[Scenario, StationMap]] = {}
_TMP = FsPath(tempfile.gettempdir()) / "gastwin-generalist-yards"


def _yard_map(seed: int) -> FsPath:
    """A 96 x 96 m yard from tools/make_scale.py's generator (plots of 32 m, 4 m roads)."""
    path = _TMP / f"yard96-{seed}.map"
    if path.is_file():
        return path
    sys.path.insert(0, str(REPO / "tools"))
    try:
        from make_scale import Yard, draw_yard
    finally:
        sys.path.pop(0)
    from planning import OccupancyGrid, largest_component
    from planning.movingai import write_map

    grid = OccupancyGrid(draw_yard(Yard("yard96", 96, 32, 4, 30, 3, 4), seed))
    grid = OccupancyGrid(largest_component(grid))  # cut-off pockets blocked, as make_scale
    _TMP.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    write_map(grid, tmp)
    tmp.replace(path)
    return path


def _family_base(family: str, station_seed: int) -> Scenario:
    heavy_map = load_scenario("pathfinding_heavy")
    if family in ("gas_station_heavy", "gas_station"):
        return load_scenario(family)
    if family == "pathfinding_heavy":
        return with_overrides(heavy_map, seed=station_seed)
    if family.startswith("movingai:"):
        path = MOVINGAI / family.split(":", 1)[1]
        return with_overrides(heavy_map, **{"station.map": str(path)}, seed=station_seed)
    if family == "yard":
        path = _yard_map(_YARD_SEED0 + station_seed)
        return with_overrides(heavy_map, **{"station.map": str(path)}, seed=station_seed)
    raise ValueError(f"unknown station family '{family}'")


def _station(family: str, station_seed: int) -> tuple[Scenario, StationMap]:
    key = (family, station_seed)
    if key not in _STATIONS:
        base = _family_base(family, station_seed)
        _STATIONS[key] = (base, build_station(base))
    return _STATIONS[key]


def sample_variant(seed: int, args: GeneralistArgs) -> tuple[Scenario, StationMap, dict[str, Any]]:
    """The scenario, station and description of episode ``seed`` (its own RNG stream)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(11,)))
    names = [f for f, _ in FAMILIES]
    weights = np.array([w for _, w in FAMILIES])
    family = names[int(rng.choice(len(names), p=weights / weights.sum()))]
    station_seed = int(rng.integers(STATION_SEEDS)) if family not in ("gas_station",) else 0
    base, station = _station(family, station_seed)
    m = int(rng.integers(args.robots_min, args.robots_max + 1))
    light = rng.random() < 0.2
    factor = float(rng.uniform(0.2, 0.7) if light else rng.uniform(0.7, 2.2))
    if family == "gas_station":  # its own (long) services: its default rate per robot
        rate = factor * base.tasks.routine_rate_per_min / base.robots.count * m
    else:
        rate = factor * HEAVY_RATE_PER_ROBOT * m
    scale = float(rng.uniform(0.7, 1.4))
    battery = float(rng.uniform(0.6, 1.5))
    slots = int(rng.choice([8, 16, 24], p=[0.2, 0.2, 0.6]))
    kinds = {
        name: {**kind.model_dump(), "service_s": kind.service_s * scale}
        for name, kind in base.tasks.kinds.items()
    }
    warm = int(rng.integers(0, args.warm_slots + 1))
    horizon = warm + args.record_slots  # record_slots after a warm-up of ``warm`` slots
    sc = with_overrides(
        base,
        **{
            "robots.count": m,
            "robots.battery_wh": base.robots.battery_wh * battery,
            "tasks.routine_rate_per_min": rate,
            "tasks.kinds": kinds,
            "tasks.emergent.service_s": base.tasks.emergent.service_s * scale,
            "tasks.candidates": slots,
            "horizon.horizon_slots": horizon,
        },
    )
    about = {
        "family": family,
        "station_seed": station_seed,
        "robots": m,
        "load_factor": factor,
        "service_scale": scale,
        "battery_scale": battery,
        "slots": slots,
        "warm_slots": warm,
    }
    return sc, station, about


# ---------------------------------------------------------------------- samples
def pad_sample(
    obs: np.ndarray, mask: np.ndarray, label: int, layout: SetLayout, pad: SetLayout
) -> tuple[np.ndarray, np.ndarray, int]:
    """One sample of ``layout`` re-laid out with ``pad``'s rows (absent rows zero, their
    mask entries False; charge and wait move to the padded slots' indices)."""
    g, robots, tasks = layout.split(obs[None, :])
    out = np.zeros(pad.size, dtype=np.float32)
    pg, pr, pt = pad.split(out[None, :])
    pg[0] = g[0]
    pr[0, : layout.max_robots] = robots[0]
    pt[0, : layout.slots] = tasks[0]
    m = np.zeros(pad.slots + 2, dtype=bool)
    m[: layout.slots] = mask[: layout.slots]
    m[pad.slots :] = mask[layout.slots :]
    if label >= layout.slots:
        label = label - layout.slots + pad.slots
    return out, m, label


class ClusterTeacher(SpatialRule):
    """Nearest with a one-step look-ahead in space: among the valid tasks (alarms first) the
    one of least ``distance + beta * (its nearest other candidate's distance from it)``, so
    of two tasks about as near it prefers the one with more work around it; with no valid
    task, charge if allowed, else wait (nearest's rule). beta = 0.3 was chosen on training
    seeds 500-507 (gas_station_heavy and pathfinding_heavy, T = 300 and 1440: +0.14, +0.35,
    +0.61, +0.15 points of completion over nearest, none significant on 8 seeds; beta 0.6
    and 1.0 and an age bonus did worse); the twin look-ahead over nearest did worse still
    (-0.9 on gas_station_heavy T = 300, seeds 500-505), so it is not the teacher."""

    def __init__(self, scenario: Scenario | None = None, beta: float = 0.3):
        # the spatial rule's defaults (one neighbour, no coordination, no charge threshold)
        super().__init__(scenario, beta=beta)


def _teacher(name: str, scenario: Scenario) -> Policy:
    """The teacher ``name``: "cluster", "lookahead", or a registered allocator, optionally
    with its parameters as ``NAME:KEY=VALUE,...`` (``--policy-set`` changes)."""
    if name == "cluster":
        return ClusterTeacher(scenario)
    if name == "lookahead":
        from agents.lookahead import LookaheadPolicy

        return LookaheadPolicy(scenario, base="nearest")
    base, _, rest = name.partition(":")
    params = parse_policy_sets(filter(None, rest.split(",")))
    return make_policy(base, scenario, **params)


def _student(actor_state: dict | None, layout: SetLayout, args: GeneralistArgs):
    if actor_state is None:
        return None
    from agents.set_net import SetScorer

    net = SetScorer(layout, args.d_model, args.layers)
    net.load_state_dict(actor_state)
    return net.eval()


def collect_episode(
    args: GeneralistArgs, seed: int, beta: float, actor_state: dict | None
) -> dict[str, Any]:
    """One warm-started episode: (obs, mask, teacher action) of every recorded decision."""
    torch.set_num_threads(1)
    sc, station, about = sample_variant(seed, args)
    layout = SetLayout(sc.robots.count, sc.tasks.candidates)
    pad = SetLayout(args.pad_robots, args.pad_slots)
    observer = SetObserver(layout, time_free=True)
    teacher = _teacher(args.teacher, sc)
    teacher.reset(seed)
    warm_policy = make_policy("nearest", sc)
    student = _student(actor_state, layout, args) if beta < 1.0 else None
    coin = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(12,)))
    fold = MetricsFold()  # the metrics, not the records: an online fold, no kept trace
    recorder = Recorder(keep=False, digest=False)
    recorder.listen(fold.feed)
    sim = Simulation(sc, seed=seed, station=station, recorder=recorder)
    warm_s = about["warm_slots"] * sc.horizon.slot_s
    xs, ms, ys = [], [], []
    agreed = skipped = 0
    decision = sim.run_until_decision()
    while decision is not None:
        mask = effective_mask(decision, args.work_conserving, args.charge_below_frac)
        student_acts = student is not None and (decision.t < warm_s or coin.random() >= beta)
        if decision.t < warm_s:
            if student_acts:
                action = _student_action(student, observer(decision, mask), mask)
            else:
                action = int(warm_policy.act(decision))
        else:
            obs = observer(decision, mask)
            label = int(teacher.act(decision))
            action = label
            if student_acts:
                action = _student_action(student, obs, mask)
            if mask[label]:
                o, m, y = pad_sample(obs, mask, label, layout, pad)
                xs.append(o)
                ms.append(m)
                ys.append(y)
                agreed += int(action == label)
            else:
                skipped += 1
        sim.answer(decision, action)
        decision = sim.run_until_decision()
    metrics = fold.result(end_t=sim.now)
    return {
        "obs": np.asarray(xs, dtype=np.float32).reshape(len(xs), pad.size),
        "masks": np.asarray(ms, dtype=bool).reshape(len(ms), pad.slots + 2),
        "labels": np.asarray(ys, dtype=np.int64),
        "agreed": agreed,
        "skipped": skipped,
        "completion_pct": metrics.completion_pct,
        **about,
    }


def _student_action(student, obs: np.ndarray, mask: np.ndarray) -> int:
    with torch.no_grad():
        logits = student(torch.as_tensor(obs).unsqueeze(0))[0].numpy()
    return int(np.argmax(np.where(mask, logits, -np.inf)))


# ---------------------------------------------------------------------- training
def generalist_checkpoint(model: ActorCritic, args: GeneralistArgs, samples: int) -> dict:
    """The checkpoint of a generalist: a set net marked ``general`` and ``time_free``."""
    data = checkpoint_dict(model, args, samples, 0)
    data.update({"general": True, "time_free": True, "imitation": True})
    data["trained_on"] = json.dumps(
        {
            "families": [f for f, _ in FAMILIES],
            "robots": [args.robots_min, args.robots_max],
            "teacher": args.teacher,
            "samples": samples,
        }
    )
    return data


def train_generalist(args: GeneralistArgs, progress: bool = True) -> dict[str, Any]:
    """DAgger rounds of warm-started collection over the distribution, and fitting; writes
    ``policy.pt``, ``log.csv`` (one row per round) and ``episodes.csv``."""
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    _teacher(args.teacher, load_scenario("gas_station_heavy"))  # a bad name fails here, at once
    pad = SetLayout(args.pad_robots, args.pad_slots)
    model = ActorCritic(pad, pad.slots + 2, 64, args.d_model, args.layers)
    out = FsPath(args.out)
    out.mkdir(parents=True, exist_ok=True)
    first = 0
    if args.init:
        from agents.checkpoints import load_checkpoint

        ck = load_checkpoint(args.init)
        model.actor.load_state_dict(ck["actor"])
        first = 1
    data: dict[str, list[np.ndarray]] = {"obs": [], "masks": [], "labels": []}
    t0 = time.perf_counter()
    history = []
    callbacks = _callbacks(args, out, model, progress)
    for rnd in range(first, first + args.rounds):
        beta = args.beta**rnd
        state = None if beta >= 1.0 else {k: v.clone() for k, v in model.actor.state_dict().items()}
        episodes = []
        for e in range(args.episodes):
            ep = collect_episode(args, args.seed * 100_000 + rnd * 1_000 + e, beta, state)
            episodes.append(ep)
            append_log(
                out / "episodes.csv",
                {
                    "round": rnd,
                    "episode": e,
                    **{k: v for k, v in ep.items() if not isinstance(v, np.ndarray)},
                    "samples": len(ep["labels"]),
                    "seconds": round(time.perf_counter() - t0, 1),
                },
            )
            if progress:
                print(
                    f"round {rnd} episode {e}: {ep['family']} M={ep['robots']} "
                    f"x{ep['load_factor']:.2f} warm {ep['warm_slots']} -> "
                    f"{len(ep['labels'])} samples, {time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
            for key in data:
                data[key].append(ep[key])
        obs = np.concatenate(data["obs"])
        masks = np.concatenate(data["masks"])
        labels = np.concatenate(data["labels"])
        losses = fit(
            model.actor, obs, masks, labels, args.epochs, args.lr, args.batch_size, args.seed + rnd
        )
        new = sum(len(ep["labels"]) for ep in episodes)
        row = {
            "round": rnd,
            "beta": beta,
            "samples": len(labels),
            "new_samples": new,
            "agreement": sum(ep["agreed"] for ep in episodes) / max(new, 1),
            "episode_completion_pct": float(np.mean([ep["completion_pct"] for ep in episodes])),
            "losses": " ".join(f"{v:.4f}" for v in losses),
            "train_accuracy": _accuracy(model.actor, obs, masks, labels),
            "seconds": round(time.perf_counter() - t0, 1),
        }
        history.append(row)
        callbacks.on_iteration(Iteration(rnd, len(labels), row))
        callbacks.on_checkpoint(Iteration(rnd, len(labels), row))
    callbacks.on_end(Iteration(first + args.rounds - 1, len(data["labels"]), last=True))
    return {
        "checkpoint": str(out / "policy.pt"),
        "seconds": time.perf_counter() - t0,
        "history": history,
    }


def _accuracy(actor: torch.nn.Module, obs, masks, labels) -> float:
    hits = 0
    with torch.no_grad():
        for s in range(0, len(labels), 4096):
            logits = masked_logits(
                actor(torch.as_tensor(obs[s : s + 4096])), torch.as_tensor(masks[s : s + 4096])
            )
            hits += int((logits.argmax(-1).numpy() == labels[s : s + 4096]).sum())
    return hits / max(len(labels), 1)


def _callbacks(
    args: GeneralistArgs, out: FsPath, model: ActorCritic, progress: bool
) -> CallbackList:
    """log.csv (a row per round), the checkpoint after every round, a line per round."""
    return CallbackList(
        [
            CsvLog(out / "log.csv"),
            SaveCheckpoint(
                out / "policy.pt",
                lambda it: generalist_checkpoint(model, args, int(it.row["samples"])),
            ),
            *([ProgressLines(_round_line)] if progress else []),
        ]
    )


def _round_line(row: Mapping[str, Any]) -> str:
    losses = row["losses"].split()
    return (
        f"round {row['round']}: {row['samples']} samples, "
        f"loss {float(losses[0]):.3f} -> {float(losses[-1]):.3f}, "
        f"accuracy {row['train_accuracy']:.3f}, agreement {row['agreement']:.3f}, "
        f"{row['seconds']:.0f} s"
    )


def parse_args(argv: Sequence[str]) -> GeneralistArgs:
    """The run's arguments from ``argv`` (:class:`UsageError` on a bad flag)."""
    from desim.cli import CommandParser

    p = CommandParser(
        prog="python -m agents.generalist",
        usage="%(prog)s [FLAG ...]",
        description="Train the generalist set network (any fleet, station, load, horizon).",
    )
    add_flags(p, GeneralistArgs)
    return parse_into(p, GeneralistArgs, argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command on ``argv`` (default: the process's); the exit status."""
    try:
        args = parse_args(sys.argv[1:] if argv is None else argv)
        result = train_generalist(args)
    except (UsageError, ScenarioError, PolicyError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"checkpoint {result['checkpoint']} in {result['seconds']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
