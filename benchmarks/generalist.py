#!/usr/bin/env python3
"""Decision latency of the generalist checkpoint (``--policy dtppo`` without a checkpoint of
its own) at M = 16 (gas_station_heavy, chi scaled with M) and on yard512 (100 robots).

    python benchmarks/generalist.py            # --decisions 2000 --checkpoint FILE, --quick

The last line is ``ratio:`` the generalist's median act over nearest's at M = 16.

Each figure is the wall time of one ``act`` (observation, network, argmax) over the first
``decisions`` decisions of a run (seed 1), p50 and p95, beside ``nearest``'s act in the same
run as the reference, and the CPU time of the thread for the same act (on a shared machine
the wall time's tail is mostly time spent waiting for a core). One torch thread.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agents.learned_policy import LearnedPolicy  # noqa: E402
from desim.policy import make_policy  # noqa: E402
from desim.scenario import load_scenario, with_overrides  # noqa: E402
from desim.sim import Simulation  # noqa: E402


def timed(sc, checkpoint: str, decisions: int) -> dict[str, float]:
    policy = LearnedPolicy(checkpoint, sc)
    nearest = make_policy("nearest", sc)
    policy.reset(1)
    sim = Simulation(sc, seed=1)
    ours, ref, cpu = [], [], []
    d = sim.run_until_decision()
    while d is not None and len(ours) < decisions:
        t = time.perf_counter()
        nearest.act(d)
        ref.append(time.perf_counter() - t)
        t, c = time.perf_counter(), time.thread_time()
        a = policy.act(d)
        ours.append(time.perf_counter() - t)
        cpu.append(time.thread_time() - c)
        sim.answer(d, a)
        d = sim.run_until_decision()
    o, r, u = np.array(ours) * 1e3, np.array(ref) * 1e3, np.array(cpu) * 1e3
    return {
        "n": len(o),
        "cpu_p50_ms": float(np.percentile(u, 50)),
        "cpu_p95_ms": float(np.percentile(u, 95)),
        "p50_ms": float(np.percentile(o, 50)),
        "p95_ms": float(np.percentile(o, 95)),
        "nearest_p50_ms": float(np.percentile(r, 50)),
        "nearest_p95_ms": float(np.percentile(r, 95)),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default=str(REPO / "agents/checkpoints/dtppo-general.pt"))
    p.add_argument("--decisions", type=int, default=2000)
    p.add_argument("--quick", action="store_true", help="200 decisions a run (the smoke test)")
    a = p.parse_args()
    if a.quick:
        a.decisions = 200
    torch.set_num_threads(1)
    heavy = load_scenario("gas_station_heavy")
    m16 = with_overrides(
        heavy,
        **{"robots.count": 16, "tasks.routine_rate_per_min": heavy.tasks.routine_rate_per_min * 4},
    )
    results = []
    for label, sc in (("gas_station_heavy M=16", m16), ("yard512 M=100", load_scenario("yard512"))):
        r = timed(sc, a.checkpoint, a.decisions)
        results.append(r)
        print(
            f"{label}: {r['n']} decisions, act p50 {r['p50_ms']:.2f} ms, p95 {r['p95_ms']:.2f} ms "
            f"(CPU time of the thread: p50 {r['cpu_p50_ms']:.2f}, p95 {r['cpu_p95_ms']:.2f} ms) "
            f"(nearest p50 {r['nearest_p50_ms']:.3f} ms, p95 {r['nearest_p95_ms']:.3f} ms)",
            flush=True,
        )
    # the reference: nearest's act on the same decisions (median wall times, M = 16)
    print(f"ratio: {results[0]['p50_ms'] / results[0]['nearest_p50_ms']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
