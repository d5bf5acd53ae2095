"""What ly's charge rule costs and saves: ``ly`` with the rule (its default, ``charge_below_frac``
0.8) and without it (None), seed by seed, on a scenario at its own load.

    python tools/ly_charge_probe.py --scenario gas_station --seeds 100-101

Prints one line per seed and setting: completion, the completion ceiling, energy charged and
the number of charges (the probe behind the note on `ly` in docs/results/README.md).
"""

from __future__ import annotations

import argparse

from agents.evaluate import parse_seeds, run_seed
from agents.ly_allocator import LyapunovPolicy
from desim.scenario import load_scenario
from desim.station import build_station


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="gas_station", help="scenario (default gas_station)")
    p.add_argument("--seeds", default="100-101", help="seeds, e.g. 100-101 (default 100-101)")
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    station = build_station(scenario)
    print("seed | charge rule | completion % | ceiling % | charged Wh | charges")
    for seed in parse_seeds(args.seeds):
        for frac in (0.8, None):
            policy = LyapunovPolicy(scenario, charge_below_frac=frac)
            m = run_seed(scenario, policy, seed, station=station).metrics()
            rule = "none" if frac is None else f"below {frac:.0%}"
            print(
                f"{seed} | {rule} | {m.completion_pct:.2f} | {m.ceiling_pct:.2f} | "
                f"{m.charged_wh:.0f} | {m.charges}",
                flush=True,
            )


if __name__ == "__main__":
    main()
