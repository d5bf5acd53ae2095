"""Training speed: our PPO trainer against sb3-contrib's MaskablePPO on the same environment.

    python benchmarks/training.py [--steps 20000] [--quick]

Both train ``gas_station`` (physical plant, cost reward: our ``drl`` variant, so that both see
only physical steps) for the same number of environment steps with the same network size
(two tanh layers of 64), rollout (4 envs x 128 steps), minibatch (256) and epochs (10), one
torch thread. Printed: environment steps per second of both (CPU time of this process, since
the machine is shared), the mean evaluation return of both after training (deterministic
policy, held-out seeds), the CPU each trainer spends per step outside the environment (the
environment's cost depends on what the policy does: a policy that waits a lot makes cheap
steps, one that serves tasks plans paths), the bare environment's decisions per second under
a random policy, and our policy's inference latency per decision.

Then the same training in wall-clock time, where worker processes count. The headline: ours
with ``--rollout independent`` (:mod:`agents.rollout`: each of ``--workers`` (default 2)
processes holds its envs and a copy of the actor, gets the weights once per iteration and
sends its whole rollout back in one message; each env samples from its own stream) against
MaskablePPO on its default in-process ``DummyVecEnv``, the two run one after the other without
the CPU-time instrumentation, each with its mean evaluation return. For information: ours in
lock step with its envs in worker processes (``agents.vec``, a round trip per step) and
MaskablePPO on ``SubprocVecEnv`` (one process per env), ours independent in-process (what the
rollout code gives without a second process), and the CPU per step of all processes. Final
line: ``ratio: <ours independent with workers / MaskablePPO (DummyVecEnv)>`` in environment
steps per wall second, both measured in this run (on a shared machine, compare the ratio, not
the absolute rates; the printed two-process speed-up says how much of a second core was free).
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agents.env import StationEnv  # noqa: E402
from agents.ppo import Args, train  # noqa: E402
from agents.shipped import LearnedPolicy  # noqa: E402
from agents.vec import EnvBatch  # noqa: E402

EVAL_SEEDS = (100, 101, 102)
ENV_CPU = [0.0]  # CPU seconds spent inside StationEnv.step / reset, by whoever trains
_step, _reset = StationEnv.step, StationEnv.reset


def _timed_step(self, action):
    t0 = time.process_time()
    try:
        return _step(self, action)
    finally:
        ENV_CPU[0] += time.process_time() - t0


def _timed_reset(self, **kw):
    t0 = time.process_time()
    try:
        return _reset(self, **kw)
    finally:
        ENV_CPU[0] += time.process_time() - t0


TRAINER_OVERHEAD: dict[str, float] = {}


def _cpu() -> float:
    return time.process_time()


ALL_CPU: dict[str, float] = {}  # CPU seconds per step of this process and its ended children
MAIN_CPU: dict[str, float] = {}  # of which this process, where there are worker processes


def _cpu_all() -> float:
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime


def episode_return(env: StationEnv, act, seed: int) -> float:
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while True:
        obs, r, _, trunc, _ = env.step(act(obs, env))
        total += r
        if trunc:
            return total


def bare_env_rate(seconds: float) -> float:
    env = StationEnv("gas_station", reward="cost")
    rng = np.random.default_rng(0)
    steps, t0, seed = 0, _cpu(), 0
    while _cpu() - t0 < seconds:
        env.reset(seed=seed)
        seed += 1
        while True:
            _, _, _, trunc, _ = env.step(int(rng.choice(np.flatnonzero(env.action_masks()))))
            steps += 1
            if trunc:
                break
    return steps / (_cpu() - t0)


def ours(
    steps: int, out: Path, workers: int = 0, rollout: str = "lockstep"
) -> tuple[float, float, LearnedPolicy, float]:
    """(steps per CPU second of this process, mean eval return, policy, steps per wall s)."""
    args = Args(
        scenario="gas_station",
        algo="drl",
        total_steps=steps,
        num_envs=4,
        num_steps=128,
        minibatch_size=256,
        update_epochs=10,
        out=str(out),
        progress=False,
        tensorboard=False,
        workers=workers,
        rollout=rollout,
    )
    t0, env0, w0, all0 = _cpu(), ENV_CPU[0], time.perf_counter(), _cpu_all()
    result = train(args)  # its worker processes have ended when it returns
    total, wall = _cpu() - t0, time.perf_counter() - w0
    label = f"ours {rollout}" + (f" with {workers} workers" if workers else " in-process")
    ALL_CPU[label] = (_cpu_all() - all0) / result.global_step
    if workers:
        MAIN_CPU[label] = total / result.global_step
    rate = result.global_step / total
    if not workers and rollout == "lockstep":
        TRAINER_OVERHEAD["ours"] = (total - (ENV_CPU[0] - env0)) / result.global_step
    env = StationEnv("gas_station", reward="cost")
    policy = LearnedPolicy(result.checkpoint, env.scenario)
    returns = [episode_return(env, lambda o, e: policy.act(e.decision), s) for s in EVAL_SEEDS]
    return rate, float(np.mean(returns)), policy, result.global_step / wall


def _gas_station_env() -> StationEnv:
    return StationEnv("gas_station", reward="cost")


def maskable(steps: int, subproc: bool = False) -> tuple[float, float, float]:
    """(steps per CPU second of this process, mean eval return, steps per wall second)."""
    from sb3_contrib import MaskablePPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    if subproc:
        envs = SubprocVecEnv([_gas_station_env] * 4, start_method="spawn")
    else:
        first = StationEnv("gas_station", reward="cost")
        envs = DummyVecEnv(
            [lambda: first]
            + [
                (lambda: StationEnv(first.scenario, reward="cost", station=first.station))
                for _ in range(3)
            ]
        )
    model = MaskablePPO(
        "MlpPolicy",
        envs,
        n_steps=128,
        batch_size=256,
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.99,
        gae_lambda=0.95,
        clip_range=0.2,
        ent_coef=0.01,
        vf_coef=0.5,
        max_grad_norm=0.5,
        policy_kwargs={"net_arch": [64, 64], "activation_fn": torch.nn.Tanh},
        seed=0,
        verbose=0,
    )
    t0, env0, w0, all0 = _cpu(), ENV_CPU[0], time.perf_counter(), _cpu_all()
    model.learn(total_timesteps=steps)
    total, wall = _cpu() - t0, time.perf_counter() - w0
    rate = steps / total
    if subproc:
        envs.close()
    elif "sb3" not in TRAINER_OVERHEAD:  # the first, instrumented run
        TRAINER_OVERHEAD["sb3"] = (total - (ENV_CPU[0] - env0)) / steps
    label = f"MaskablePPO {'SubprocVecEnv' if subproc else 'DummyVecEnv'}"
    ALL_CPU[label] = (_cpu_all() - all0) / steps
    env = StationEnv("gas_station", reward="cost")

    def act(obs, e):
        action, _ = model.predict(obs, action_masks=e.action_masks(), deterministic=True)
        return int(action)

    returns = [episode_return(env, act, s) for s in EVAL_SEEDS]
    return rate, float(np.mean(returns)), steps / wall


def inference_latency(policy: LearnedPolicy, n: int) -> tuple[float, float]:
    env = StationEnv("gas_station", reward="cost")
    env.reset(seed=7)
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        action = policy.act(env.decision)
        times.append(time.perf_counter() - t0)
        _, _, _, trunc, _ = env.step(action)
        if trunc:
            env.reset(seed=8)
    arr = np.array(times) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 95))


def collect_rate(n_envs: int, workers: int, iterations: int, rollout: str = "lockstep") -> float:
    """Environment steps per wall second of rollout collection alone (``drl``, untrained
    actor, ``iterations`` x 128 steps of ``n_envs`` envs), in-process or with workers, in
    lock step (``agents.vec``) or independent (``agents.rollout``)."""
    from agents.actor_critic import ActorCritic
    from agents.collect import Collector
    from agents.env import observation_layout
    from agents.ppo import env_specs
    from agents.rollout import IndependentCollector, RolloutPool
    from agents.vec import make_batch

    args = Args(scenario="gas_station", algo="drl", progress=False, tensorboard=False)
    specs = env_specs(args, "physical", "cost", n_envs)
    closer: RolloutPool | EnvBatch
    if rollout == "independent":
        closer = RolloutPool({"phys": specs}, {"phys": list(range(n_envs))}, args, workers)
        collector: Collector | IndependentCollector = IndependentCollector(closer, "phys", args)
    else:
        closer = make_batch(specs, workers)
        collector = Collector(closer, list(range(n_envs)), args)
    try:
        model = ActorCritic(
            observation_layout(collector.scenario), collector.n_actions, args.hidden
        )
        rng = torch.Generator().manual_seed(0)
        t0 = time.perf_counter()
        for _ in range(iterations):
            collector.collect(model, 128, rng)
        return iterations * 128 * n_envs / (time.perf_counter() - t0)
    finally:
        closer.close()


def _spin(n: int) -> int:
    total = 0
    for i in range(n):
        total += i * i
    return total


def two_process_speedup(n: int) -> float:
    """Wall time of two pure-Python busy loops one after the other / in two processes: what
    this machine gives two processes right now (2.0 on two free cores)."""
    import multiprocessing as mp

    t0 = time.perf_counter()
    _spin(n), _spin(n)
    serial = time.perf_counter() - t0
    with mp.get_context("spawn").Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start-up outside the timing
        t0 = time.perf_counter()
        pool.map(_spin, [n, n])
        parallel = time.perf_counter() - t0
    return serial / parallel


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--quick", action="store_true", help="2,048 steps each: a smoke run")
    p.add_argument("--workers", type=int, default=2, help="our env worker processes (wall run)")
    a = p.parse_args()
    steps = 2048 if a.quick else a.steps
    torch.set_num_threads(1)
    torch.optim.Adam(
        torch.nn.Linear(2, 2).parameters()
    )  # pay torch's one-off optimizer import here
    print(
        f"machine: {torch.get_num_threads()} torch thread, torch {torch.__version__}, steps {steps} each"
    )
    print(
        f"bare env decisions per CPU second (random policy): {bare_env_rate(1.0 if a.quick else 5.0):.0f}"
    )
    StationEnv.step, StationEnv.reset = _timed_step, _timed_reset
    with tempfile.TemporaryDirectory() as tmp:
        our_rate, our_ret, policy, our_wall = ours(steps, Path(tmp))
    print(f"ours (agents.ppo, drl) steps per CPU second: {our_rate:.0f}")
    print(f"ours mean evaluation return (seeds {EVAL_SEEDS}): {our_ret:.3f}")
    StationEnv.step, StationEnv.reset = _timed_step, _timed_reset
    sb3_rate, sb3_ret, sb3_wall = maskable(steps)
    print(f"MaskablePPO steps per CPU second: {sb3_rate:.0f}")
    print(f"MaskablePPO mean evaluation return (seeds {EVAL_SEEDS}): {sb3_ret:.3f}")
    StationEnv.step, StationEnv.reset = _step, _reset
    ours_ms, sb3_ms = TRAINER_OVERHEAD["ours"] * 1e3, TRAINER_OVERHEAD["sb3"] * 1e3
    print(
        f"trainer CPU per step outside the environment: ours {ours_ms:.3f} ms, MaskablePPO {sb3_ms:.3f} ms"
    )
    print(f"trainer-only speed-up (MaskablePPO overhead / ours): {sb3_ms / ours_ms:.3f}")
    med, p95 = inference_latency(policy, 200 if a.quick else 2000)
    print(f"policy inference per decision: median {med:.3f} ms, p95 {p95:.3f} ms")
    print(f"in-process ratio (ours / MaskablePPO, steps per CPU second): {our_rate / sb3_rate:.3f}")
    StationEnv.step, StationEnv.reset = _step, _reset  # the wall runs: no instrumentation
    with tempfile.TemporaryDirectory() as tmp:
        _, ind_ret, _, ind_wall = ours(steps, Path(tmp), a.workers, "independent")
    _, dummy_ret, dummy_wall = maskable(steps)
    with tempfile.TemporaryDirectory() as tmp:
        _, _, _, lock_wall = ours(steps, Path(tmp), workers=a.workers)
    _, _, sub_wall = maskable(steps, subproc=True)
    with tempfile.TemporaryDirectory() as tmp:  # the quicker code without a second process
        _, _, _, ind_local_wall = ours(steps, Path(tmp), 0, "independent")
    print(f"load averages: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(
        f"steps per wall second: ours independent with {a.workers} workers {ind_wall:.0f}, "
        f"MaskablePPO DummyVecEnv {dummy_wall:.0f}; ours in-process {our_wall:.0f}, "
        f"ours lock step with {a.workers} workers {lock_wall:.0f}, "
        f"MaskablePPO SubprocVecEnv {sub_wall:.0f}, ours independent in-process "
        f"{ind_local_wall:.0f}"
    )
    print(
        f"mean evaluation return (seeds {EVAL_SEEDS}) after {steps} steps: ours independent "
        f"with {a.workers} workers {ind_ret:.3f}, MaskablePPO DummyVecEnv {dummy_ret:.3f}"
    )
    print(
        "CPU per step, all processes (start-up included): "
        + ", ".join(
            f"{k} {v * 1e3:.3f} ms"
            + (f" (this process {MAIN_CPU[k] * 1e3:.3f} ms)" if k in MAIN_CPU else "")
            for k, v in ALL_CPU.items()
        )
    )
    print(f"ours independent with workers / MaskablePPO SubprocVecEnv: {ind_wall / sub_wall:.3f}")
    print(f"ours lock step with workers / MaskablePPO DummyVecEnv: {lock_wall / dummy_wall:.3f}")
    iters = 1 if a.quick else 8
    modes = [(4, 0, "lockstep"), (4, a.workers, "lockstep"), (4, 0, "independent")]
    modes += [(4, a.workers, "independent"), (16, 0, "lockstep"), (16, a.workers, "independent")]
    rates = {(n, w, m): collect_rate(n, w, iters, m) for n, w, m in modes}
    print(
        "collection alone, steps per wall second: "
        + ", ".join(
            f"{n} envs {m} {'in-process' if not w else f'{w} workers'} {r:.0f}"
            for (n, w, m), r in rates.items()
        )
    )
    spin = 2_000_000 if a.quick else 20_000_000
    print(f"pure-CPU speed-up of two processes over one: {two_process_speedup(spin):.2f}")
    print(f"ratio: {ind_wall / dummy_wall:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
