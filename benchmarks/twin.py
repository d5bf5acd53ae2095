"""Twin benchmark: snapshot, restore, fork and look-ahead costs against one PPO update.

Run from the repository root::

    python benchmarks/twin.py [--quick] [--seed N]

All figures come from one run, one figure a line. On ``gas_station`` and on
``gas_station_complex`` with 20 robots, each after the plant (seed ``--seed``, default 1) ran one
simulated hour with greedy:

1. ``Simulation.snapshot()``, ``Simulation.from_snapshot`` (restore), ``Simulation.fork()`` and
   the JSON round trip (``to_dict`` + ``json.dumps`` + ``json.loads`` + ``from_dict``, with its
   four parts): median and p95 over ``--repeat`` calls (50; 10 with ``--quick``).
2. A 10-minute look-ahead of the synced twin: ``Twin.lookahead(greedy, 600 s,
   arrivals="sample", seed=0)``, fork included, median and p95; for information the twin's
   fork alone, and the look-ahead with sample seeds 0, 1, ... (different arrivals each).
3. Interleaved with 2. (one round each, so that both see the same load): the plant's own rate over the following simulated hour (3600 s to 7200 s): the plant
   rebuilt with the same seed, run to 3600 s untimed, then ``advance(7200)`` timed, median
   over repeats; the default in-memory recorder (kept records and their SHA-256 digest). For
   information: the same without the digest, CPU times (``time.process_time``), and the one
   timed hour of the benchmarked plant itself (its twin's calibrator listening).

Then, on the CPU with torch, a stand-in PPO update of the shape MODEL.md section 10 gives
(rollout 2048, minibatch 256, 10 epochs; actor and critic MLPs 80-64-64, tanh, 10 actions,
masked logits, clipped surrogate + value loss + entropy bonus, Adam lr 3e-4, grad-norm clip
0.5), with ``torch.set_num_threads`` 1 and 2, median and p95, written before the PPO trainer
landed. For information, the landed ``agents.ppo.ppo_update`` on synthetic data of its own
observation (1 thread, as its ``train`` runs). The issue's requirement is printed as the ratio
of the gas_station look-ahead (fork included) to one update. ``--quick`` times one epoch of
each update and scales it by 10.

The last line is ``ratio: <look-ahead sim-s per wall-s / plant sim-s per wall-s>`` on
gas_station, the look-ahead rate being 600 s over the median look-ahead time (fork included).
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import statistics
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

import numpy as np
import simpy

ROOT = FsPath(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from desim import snapshot as snapshot_mod  # noqa: E402 - after the sys.path line
from desim.policy import make_policy  # noqa: E402
from desim.scenario import Scenario, load_scenario, with_overrides  # noqa: E402
from desim.sim import Simulation  # noqa: E402
from desim.station import StationMap, build_station  # noqa: E402
from desim.trace import Recorder  # noqa: E402
from desim.twin import Twin  # noqa: E402

WARM_S = 3600.0  # the plant runs this long before anything is measured
NEXT_S = 3600.0  # the plant's own rate is timed over this much more
LOOKAHEAD_S = 600.0

# the PPO stand-in (MODEL.md section 10: rollout 2048, minibatch 256, 10 epochs)
OBS_DIM, HIDDEN, N_ACTIONS = 80, 64, 10
ROLLOUT, MINIBATCH, EPOCHS = 2048, 256, 10
LR, MAX_GRAD_NORM, CLIP_EPS, VF_COEF, ENT_COEF = 3e-4, 0.5, 0.2, 0.5, 0.01


# ---------------------------------------------------------------------- timing helpers
def timed(fn: Callable[[], Any], repeat: int, warmup: int = 2) -> list[float]:
    """Wall seconds of ``repeat`` calls of ``fn`` after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    gc.collect()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def p95(xs: list[float]) -> float:
    return float(np.percentile(xs, 95))


def ms(xs: list[float]) -> str:
    return f"median {statistics.median(xs) * 1e3:.3f} ms, p95 {p95(xs) * 1e3:.3f} ms (n={len(xs)})"


# ---------------------------------------------------------------------- the plant side
def warm_plant(
    sc: Scenario, seed: int, station: StationMap, recorder: Recorder | None = None
) -> tuple[Simulation, Any]:
    """The plant of ``seed`` after WARM_S of greedy, and its policy (to go on with)."""
    sim = Simulation(sc, seed=seed, station=station, recorder=recorder)
    policy = make_policy("greedy", sc)
    policy.reset(seed)
    sim.advance(WARM_S, policy)
    return sim, policy


def describe(label: str, sim: Simulation) -> None:
    status = Counter(r.status.value for r in sim.robots)
    robots = ", ".join(f"{k} {v}" for k, v in sorted(status.items()))
    print(
        f"{label} state at {sim.now:g} s: robots {robots}; open tasks {len(sim.tasks)}, "
        f"waiting in Q {len(sim.queue)}; {sim.recorder.count} trace records so far"
    )


def bench_snapshots(label: str, sc: Scenario, physical: Simulation, repeat: int) -> None:
    """Section 1."""
    snap = physical.snapshot()
    station = physical.station
    blob = json.dumps(snapshot_mod.to_dict(snap))
    print(f"{label} snapshot JSON size: {len(blob)} bytes")
    print(f"{label} snapshot: {ms(timed(physical.snapshot, repeat))}")
    restore = timed(lambda: Simulation.from_snapshot(snap, sc, station=station), repeat)
    print(f"{label} restore (from_snapshot): {ms(restore)}")
    print(f"{label} fork: {ms(timed(physical.fork, repeat))}")

    def round_trip() -> None:
        back = snapshot_mod.from_dict(json.loads(json.dumps(snapshot_mod.to_dict(snap))))
        if back != snap:
            raise AssertionError("JSON round trip changed the snapshot")

    print(f"{label} JSON round trip: {ms(timed(round_trip, repeat))}")
    data = snapshot_mod.to_dict(snap)
    loaded = json.loads(blob)
    parts = [
        ("to_dict", lambda: snapshot_mod.to_dict(snap)),
        ("json.dumps", lambda: json.dumps(data)),
        ("json.loads", lambda: json.loads(blob)),
        ("from_dict", lambda: snapshot_mod.from_dict(loaded)),
    ]
    for name, fn in parts:
        print(f"{label} JSON round trip part {name}: {ms(timed(fn, repeat))}")


def bench_twin_and_plant(
    label: str, sc: Scenario, seed: int, physical: Simulation, policy: Any, repeat: int
) -> tuple[float, float, float, list[float], float]:
    """Sections 2 and 3, interleaved: each round times one look-ahead with sample seed 0, one
    with sample seed ``round``, and the plant's next hour with and without the trace digest,
    so that all four see the same load of the machine. Returns the median look-ahead time with
    seed 0 and over seeds, the plant's median sim-s/wall-s, the per-round ratios, and the
    ratio by CPU time."""
    twin_policy = make_policy("greedy", sc)
    twin_policy.reset(0)
    twin = Twin(physical, twin_policy)
    twin.sync_now()
    station = physical.station
    end = WARM_S + NEXT_S

    def lookahead(sample_seed: int) -> tuple[float, float, int]:
        policy = make_policy("greedy", sc)
        policy.reset(sample_seed)
        c0, t0 = time.process_time(), time.perf_counter()
        _, events = twin.lookahead(policy, LOOKAHEAD_S, arrivals="sample", seed=sample_seed)
        return time.perf_counter() - t0, time.process_time() - c0, len(events)

    def plant_hour(digest: bool) -> tuple[float, float, int]:
        rec = Recorder() if digest else Recorder(keep=True, digest=False)
        sim, pol = warm_plant(sc, seed, station, rec)
        before = rec.count
        c0, t0 = time.process_time(), time.perf_counter()
        sim.advance(end, pol)
        return time.perf_counter() - t0, time.process_time() - c0, rec.count - before

    for _ in range(2):  # warm-up
        lookahead(0)
        plant_hour(True)
    rounds: list[tuple[tuple[float, float, int], ...]] = []
    for i in range(repeat):
        gc.collect()
        rounds.append((lookahead(0), lookahead(i), plant_hour(True), plant_hour(False)))
    look, spread, plant, quiet = (list(col) for col in zip(*rounds, strict=True))
    wall = [[x[0] for x in col] for col in (look, spread, plant, quiet)]
    cpu = [[x[1] for x in col] for col in (look, spread, plant, quiet)]
    look_s, spread_s, plant_s, quiet_s = (statistics.median(w) for w in wall)

    print(
        f"{label} fork + {LOOKAHEAD_S:g} s look-ahead (sample seed 0, {look[0][2]} records): "
        f"{ms(wall[0])}"
    )
    print(f"{label} look-ahead sim-s/wall-s: {LOOKAHEAD_S / look_s:.0f}")
    counts = [x[2] for x in spread]
    print(
        f"{label} fork + {LOOKAHEAD_S:g} s look-ahead over sample seeds 0-{repeat - 1} "
        f"({min(counts)}-{max(counts)} records, median {statistics.median(counts):g}): "
        f"{ms(wall[1])}"
    )
    print(f"{label} look-ahead sim-s/wall-s over sample seeds: {LOOKAHEAD_S / spread_s:.0f}")
    print(f"{label} twin fork alone (arrivals=sample): {ms(timed(twin.fork, repeat))}")
    print(
        f"{label} plant advance {WARM_S:g}-{end:g} s ({plant[0][2]} records, default recorder): "
        f"{ms(wall[2])}"
    )
    plant_rate = NEXT_S / plant_s
    print(f"{label} plant sim-s/wall-s: {plant_rate:.0f}")
    print(f"{label} plant sim-s/wall-s without the trace digest: {NEXT_S / quiet_s:.0f}")
    for name, col in (("look-ahead (seed 0)", cpu[0]), ("plant hour", cpu[2])):
        print(f"{label} {name} CPU time: median {statistics.median(col) * 1e3:.3f} ms")
    c0, t0 = time.process_time(), time.perf_counter()
    physical.advance(end, policy)
    once, once_cpu = time.perf_counter() - t0, time.process_time() - c0
    print(
        f"{label} benchmarked plant's own next hour (twin calibrator listening, once): "
        f"{once * 1e3:.3f} ms wall, {once_cpu * 1e3:.3f} ms CPU"
    )
    per_round = [(LOOKAHEAD_S / a[0]) / (NEXT_S / b[0]) for a, b in zip(look, plant, strict=True)]
    by_cpu = (LOOKAHEAD_S / statistics.median(cpu[0])) / (NEXT_S / statistics.median(cpu[2]))
    return look_s, spread_s, plant_rate, per_round, by_cpu


def bench_scenario(
    label: str, sc: Scenario, seed: int, repeat: int
) -> tuple[float, float, float, list[float], float]:
    t0 = time.perf_counter()
    station = build_station(sc)
    print(f"{label} station build: {time.perf_counter() - t0:.3f} s")
    physical, policy = warm_plant(sc, seed, station)
    describe(label, physical)
    bench_snapshots(label, sc, physical, repeat)
    return bench_twin_and_plant(label, sc, seed, physical, policy, repeat)


# ---------------------------------------------------------------------- the PPO stand-in
def ppo_update_times(
    threads: int, repeat: int, warmup: int, epochs: int = EPOCHS
) -> tuple[list[float], list[float]]:
    """Wall and CPU seconds of ``repeat`` PPO updates (after ``warmup`` untimed ones) on
    ``threads`` threads. With ``epochs`` < EPOCHS only that many epochs run and the times are
    scaled to a whole update (``--quick`` only: every epoch does the same work).

    One update is what a trainer's ``train()`` does with a full rollout buffer: ``EPOCHS``
    passes over it in shuffled minibatches, each a forward pass of both networks, the loss,
    backward, the gradient-norm clip and an Adam step (80 steps). Collecting the rollout and
    computing GAE are not part of it."""
    import torch
    from torch import nn

    torch.set_num_threads(threads)
    torch.manual_seed(0)

    def mlp(out: int) -> nn.Module:
        return nn.Sequential(
            nn.Linear(OBS_DIM, HIDDEN),
            nn.Tanh(),
            nn.Linear(HIDDEN, HIDDEN),
            nn.Tanh(),
            nn.Linear(HIDDEN, out),
        )

    actor, critic = mlp(N_ACTIONS), mlp(1)
    params = [*actor.parameters(), *critic.parameters()]
    optim = torch.optim.Adam(params, lr=LR, eps=1e-5)

    # a synthetic rollout: what the trainer would hold after 2048 steps
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(ROLLOUT, OBS_DIM, generator=gen)
    mask = torch.rand(ROLLOUT, N_ACTIONS, generator=gen) < 0.6
    mask[:, -1] = True  # "wait" is always allowed
    with torch.no_grad():
        logits = actor(obs).masked_fill(~mask, -1e8)
        dist = torch.distributions.Categorical(logits=logits)
        actions = dist.sample()  # from torch's global generator, seeded above
        old_logp = dist.log_prob(actions)
        old_values = critic(obs).squeeze(-1)
    returns = old_values + torch.randn(ROLLOUT, generator=gen)
    advantages = returns - old_values

    def update() -> None:
        for _ in range(epochs):
            order = torch.randperm(ROLLOUT, generator=gen)
            for start in range(0, ROLLOUT, MINIBATCH):
                idx = order[start : start + MINIBATCH]
                adv = advantages[idx]
                adv = (adv - adv.mean()) / (adv.std() + 1e-8)
                dist = torch.distributions.Categorical(
                    logits=actor(obs[idx]).masked_fill(~mask[idx], -1e8)
                )
                ratio = torch.exp(dist.log_prob(actions[idx]) - old_logp[idx])
                surrogate = torch.min(
                    ratio * adv, torch.clamp(ratio, 1 - CLIP_EPS, 1 + CLIP_EPS) * adv
                )
                value_loss = (critic(obs[idx]).squeeze(-1) - returns[idx]).pow(2).mean()
                loss = -surrogate.mean() + VF_COEF * value_loss - ENT_COEF * dist.entropy().mean()
                optim.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(params, MAX_GRAD_NORM)
                optim.step()

    for _ in range(warmup):
        update()
    walls, cpus = [], []
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        update()
        walls.append((time.perf_counter() - t0) * EPOCHS / epochs)
        cpus.append((time.process_time() - c0) * EPOCHS / epochs)
    return walls, cpus


def bench_ppo(repeat: int, quick: bool) -> dict[int, float]:
    import torch

    print(
        f"PPO stand-in: actor and critic MLPs {OBS_DIM}-{HIDDEN}-{HIDDEN} tanh, {N_ACTIONS} "
        f"actions, {EPOCHS} epochs x {ROLLOUT // MINIBATCH} minibatches of {MINIBATCH} "
        f"(rollout {ROLLOUT}), torch {torch.__version__}"
    )
    medians = {}
    epochs = 1 if quick else EPOCHS  # quick: one epoch timed, x10 (a thread pool under load
    # can make a 2-thread update take many seconds)
    for threads in (1, 2):
        walls, cpus = ppo_update_times(threads, repeat, 1, epochs)
        medians[threads] = statistics.median(walls)
        name = f"{threads} thread{'s' if threads > 1 else ''}"
        if epochs < EPOCHS:
            name += f" ({epochs} of {EPOCHS} epochs timed, scaled)"
        print(f"PPO update, {name}: {ms(walls)}")
        print(f"PPO update, {name}, CPU time: median {statistics.median(cpus) * 1e3:.3f} ms")
    return medians


def bench_landed_ppo(repeat: int, quick: bool) -> dict[str, float]:
    """For information: the update of the PPO trainer that landed (``agents.ppo.ppo_update``,
    its own ActorCritic on the gas_station observation) on synthetic data, 1 thread as its
    ``train`` sets: with its default Args (actor on the twin steps, critic on the physical
    ones) and with a 2048-sample rollout for both. Printed, not used by the ratio."""
    import torch

    try:
        from agents.actor_critic import ActorCritic
        from agents.env import observation_layout
        from agents.ppo import Args, ppo_update
    except Exception as err:  # the trainer is young: report, do not fail the benchmark
        print(f"landed PPO update: not measured ({type(err).__name__}: {err})")
        return {}
    torch.set_num_threads(1)
    torch.manual_seed(0)
    sc = load_scenario("gas_station")
    layout = observation_layout(sc)
    n_actions = sc.tasks.candidates + 2
    base = Args()
    epochs = 1 if quick else base.update_epochs
    args = dataclasses.replace(base, update_epochs=epochs)
    default_n = base.num_envs * base.num_steps
    twin_n = max(1, round(base.num_steps * base.twin_ratio)) * base.num_envs
    rng = np.random.default_rng(0)

    def flat(n: int) -> dict[str, np.ndarray]:
        masks = rng.random((n, n_actions)) < 0.6
        masks[:, -1] = True
        return {
            "obs": rng.standard_normal((n, layout.size)).astype(np.float32),
            "actions": np.array([rng.choice(np.flatnonzero(m)) for m in masks], np.int64),
            "logprobs": np.full(n, -np.log(n_actions), np.float32),
            "masks": masks,
            "advantages": rng.standard_normal(n).astype(np.float32),
            "returns": rng.standard_normal(n).astype(np.float32),
        }

    out = {}
    cases = [
        (f"default Args, actor {twin_n} twin + critic {default_n} phys samples", twin_n, default_n),
        (f"rollout {ROLLOUT} for actor and critic", ROLLOUT, ROLLOUT),
    ]
    for name, n_actor, n_critic in cases:
        model = ActorCritic(layout, n_actions, base.hidden)
        optim = (  # actor and critic have their own optimisers (agents.ppo)
            torch.optim.Adam(model.actor.parameters(), lr=base.lr_actor, eps=1e-5),
            torch.optim.Adam(model.critic.parameters(), lr=base.lr_critic, eps=1e-5),
        )
        actor_flat, critic_flat = flat(n_actor), flat(n_critic)
        scale = base.update_epochs / epochs
        walls = [
            t * scale
            for t in timed(
                lambda m=model, o=optim, a=actor_flat, c=critic_flat: ppo_update(
                    m, o, a, c, args, rng
                ),
                repeat,
                warmup=1,
            )
        ]
        suffix = f" ({epochs} of {base.update_epochs} epochs timed, scaled)" if quick else ""
        print(f"landed PPO update (agents.ppo.ppo_update, {name}), 1 thread{suffix}: {ms(walls)}")
        out[name] = statistics.median(walls)
    return out


# ---------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="a few seconds: fewer repeats")
    p.add_argument("--seed", type=int, default=1, help="the plant's seed (default 1)")
    p.add_argument("--repeat", type=int, help="repeats of each timing (default 50, quick 10)")
    args = p.parse_args(argv)
    repeat = args.repeat or (10 if args.quick else 50)
    ppo_repeat = 2 if args.quick else 10

    import torch  # before any timing: its import must not disturb the figures

    versions = (
        f"SimPy {simpy.__version__}",
        f"numpy {np.__version__}",
        f"torch {torch.__version__}",
    )
    print(machine_line(*versions))
    print(f"plant seed {args.seed}, warmed {WARM_S:g} s with greedy; look-ahead policy greedy")
    scenarios = [
        ("gas_station", load_scenario("gas_station")),
        (
            "gas_station_complex 20 robots",
            with_overrides(load_scenario("gas_station_complex"), **{"robots.count": 20}),
        ),
    ]
    results = {label: bench_scenario(label, sc, args.seed, repeat) for label, sc in scenarios}
    ppo = bench_ppo(ppo_repeat, args.quick)
    landed = bench_landed_ppo(ppo_repeat, args.quick)

    look_s, spread_s, plant_rate, per_round, by_cpu = results["gas_station"]
    for threads, update_s in ppo.items():
        print(
            f"gas_station fork + look-ahead / PPO update ({threads} thread"
            f"{'s' if threads > 1 else ''}): {look_s / update_s:.5f}"
        )
    for name, update_s in landed.items():
        print(
            f"gas_station fork + look-ahead / landed PPO update ({name}): {look_s / update_s:.5f}"
        )
    print(
        "gas_station look-ahead rate / plant rate over sample seeds 0-"
        f"{repeat - 1} (information): {(LOOKAHEAD_S / spread_s) / plant_rate:.3f}"
    )
    print(
        f"gas_station ratio per interleaved round (information): median "
        f"{statistics.median(per_round):.3f}, p5 {np.percentile(per_round, 5):.3f}, "
        f"p95 {p95(per_round):.3f} (n={len(per_round)})"
    )
    print(f"gas_station ratio by CPU time (information): {by_cpu:.3f}")
    print(f"ratio: {(LOOKAHEAD_S / look_s) / plant_rate:.3f}")


if __name__ == "__main__":
    main()
