"""What order updates save: ``--order-updates on`` against a new order per task, paired seeds.

Run from the repository root::

    python benchmarks/order_updates.py [--quick] [--scenario gas_station_heavy]
        [--seeds 101 ... 108] [--dt 1.0] [--lookahead-s 5] [--policy nearest] [--horizon-slots T]

For each seed, the master and the emulated fleet of the scenario run twice in one process
(:class:`desim.fleet.loopback.Loopback`: every message through its JSON payload, as on the bus,
without a broker), once with a new order per task and once with order updates
(:mod:`desim.fleet.updates`), the same seed (same arrivals, alarms, noise and faults) for
both. ``--dt`` is the master's cycle in simulated seconds: the emulator reports, the master
reads and decides, the emulator receives, every ``dt`` s; it is the round trip an AGV waits at
an inspected point for its next order (a real master's cycle and a state's trip are of that
order; on the loopback bus at ``--speed 60`` it is about one simulated second).

Per mode: the completion rate, the tasks completed, the idle time between tasks (from an
inspection's end to the AGV's next move or next inspection; within two cycles the AGV waited
for its order, longer for work, i.e. no task it could take), the messages the master sent
(orders, order updates, instant actions) and all messages on the bus. Final line
``ratio: <tasks completed with updates / without>`` over all seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import machine_line  # noqa: E402
from desim.fleet.loopback import Loopback  # noqa: E402
from desim.scenario import load_scenario, with_run_options  # noqa: E402


class Tap:
    """Counts the messages on the bus, and those the master sent."""

    def __init__(self):
        self.sent: dict[str, int] = {}
        self.total = 0
        self.updates = 0

    def __call__(self, o) -> None:
        self.total += 1
        sub = o.topic.rsplit("/", 1)[-1]
        if sub in ("order", "instantActions"):
            self.sent[sub] = self.sent.get(sub, 0) + 1
            if sub == "order" and json.loads(o.payload)["orderUpdateId"]:
                self.updates += 1


def run(
    scenario: str,
    seed: int,
    policy: str,
    dt: float,
    updates: bool,
    slots: int | None,
    lookahead_s: float = 5.0,
):
    sc = load_scenario(scenario)
    if slots is not None:
        sc = with_run_options(sc, horizon_slots=slots)
    box: dict = {}
    loop = Loopback(
        sc,
        policy,
        seed,
        tap=lambda o: box["tap"](o) if "tap" in box else None,
        master_kwargs={"order_updates": updates, "lookahead_s": lookahead_s},
    )
    tap = box["tap"] = Tap()
    t0 = time.process_time()
    loop.run(sc.horizon.horizon_s, dt)
    s = loop.master.summary()
    # from an inspection's end to the AGV's next move or inspection: within two cycles it
    # waited for its order (the round trip), longer for work (no task it could take)
    gaps = [g for a in loop.emulator.agvs for _t, g in a.gaps_s]
    work = [g for g in gaps if g > 2 * dt]
    gaps = [g for g in gaps if g <= 2 * dt]
    return {
        "completion_pct": s["completion_pct"],
        "completed": s["completed"],
        "generated": s["generated"],
        "accounted": s["accounted"],
        "gap_mean_s": statistics.fmean(gaps) if gaps else 0.0,
        "gaps": len(gaps),
        "idle_s": sum(gaps),
        "zero": sum(g <= 1e-9 for g in gaps),
        "work_s": sum(work),
        "work": len(work),
        "orders": tap.sent.get("order", 0),
        "updates": tap.updates,
        "instant": tap.sent.get("instantActions", 0),
        "messages": tap.total,
        "cpu_s": time.process_time() - t0,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="one seed, 30 slots (the smoke run)")
    p.add_argument("--scenario", default="gas_station_heavy")
    p.add_argument("--policy", default="nearest")
    p.add_argument("--seeds", type=int, nargs="+", default=list(range(101, 109)))
    p.add_argument("--dt", type=float, default=1.0, help="the master's cycle (simulated s)")
    p.add_argument("--horizon-slots", type=int, default=None, help="default: the scenario's")
    p.add_argument(
        "--lookahead-s", type=float, default=5.0, help="the master's --order-update-lookahead-s"
    )
    args = p.parse_args(argv)
    seeds, slots = (args.seeds[:1], 30) if args.quick else (args.seeds, args.horizon_slots)
    print(machine_line())
    print(
        f"{args.scenario}, {args.policy}, master cycle {args.dt:g} s, look-ahead "
        f"{args.lookahead_s:g} s, seeds {seeds}, "
        f"{'horizon ' + str(slots) + ' slots' if slots else 'full horizon'}"
    )
    head = (
        "| seed | mode | completion % | completed/generated | waiting for the order: mean s "
        "(gaps, of them 0 s), total s | waiting for work: gaps, total s | orders + updates + "
        "instant actions sent | all messages |"
    )
    print(head)
    print("|" + "---|" * 8)
    totals = {False: [], True: []}
    for seed in seeds:
        for updates in (False, True):
            r = run(args.scenario, seed, args.policy, args.dt, updates, slots, args.lookahead_s)
            totals[updates].append(r)
            print(
                f"| {seed} | {'updates' if updates else 'new order per task'} | "
                f"{r['completion_pct']:.2f} | {r['completed']}/{r['generated']} | "
                f"{r['gap_mean_s']:.2f} ({r['gaps']}, {r['zero']}), {r['idle_s']:.0f} | "
                f"{r['work']}, {r['work_s']:.0f} | "
                f"{r['orders'] - r['updates']} + {r['updates']} + {r['instant']} | "
                f"{r['messages']} |",
                flush=True,
            )
            assert r["accounted"], (seed, updates, r)
    off, on = totals[False], totals[True]
    d_pct = [b["completion_pct"] - a["completion_pct"] for a, b in zip(off, on, strict=True)]
    d_idle = [b["idle_s"] - a["idle_s"] for a, b in zip(off, on, strict=True)]
    half = 0.0
    if len(d_pct) > 1:
        from scipy.stats import t as student

        half = student.ppf(0.975, len(d_pct) - 1) * statistics.stdev(d_pct) / len(d_pct) ** 0.5
    print(
        f"paired difference (updates - new orders) over {len(seeds)} seeds: completion "
        f"{statistics.fmean(d_pct):+.2f} points, 95% CI +-{half:.2f} "
        f"(per seed {', '.join(f'{d:+.2f}' for d in d_pct)}); "
        f"waiting for the order {statistics.fmean(d_idle):+.0f} s per run "
        f"(mean gap {statistics.fmean(a['gap_mean_s'] for a in off):.2f} s -> "
        f"{statistics.fmean(b['gap_mean_s'] for b in on):.2f} s); master messages "
        f"{sum(a['orders'] + a['instant'] for a in off)} -> "
        f"{sum(b['orders'] + b['instant'] for b in on)}"
    )
    ratio = sum(b["completed"] for b in on) / max(sum(a["completed"] for a in off), 1)
    print(f"ratio: {ratio:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
