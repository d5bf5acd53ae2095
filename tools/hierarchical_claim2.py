#!/usr/bin/env python3
"""Claim 2 of the heavy regime over three training seeds, with their spread in the interval.

    python tools/hierarchical_claim2.py [--scenario gas_station_heavy]

Reads the per-run JSON of docs/results/heavy/ (training seed 1: ``<scenario>_learned.json`` or
``<scenario>.json``,
seeds 2 and 3: ``<scenario>_seeds23*.json``) and prints Ly+DTPPO minus DTPPO-no-Ly in
completion and time in system, as a hierarchical bootstrap over training and evaluation seeds
(:func:`agents.experiments.stats.hierarchical_gap`), beside the interval over evaluation seeds
of seed-averaged runs that docs/results/README.md quoted before issue 24.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from agents.experiments.results import ResultRow, Setting  # noqa: E402
from agents.experiments.stats import gap_between, hierarchical_gap  # noqa: E402


def rows_of(scenario: str) -> list[ResultRow]:
    heavy = REPO / "docs" / "results" / "heavy"
    first = heavy / f"{scenario}_learned.json"
    if not first.is_file():
        first = heavy / f"{scenario}.json"  # pathfinding_heavy's runs of training seed 1
    if not first.is_file():
        return []
    files = [first, *sorted(heavy.glob(f"{scenario}_seeds23*.json"))]
    rows = []
    for path in files:
        for r in json.loads(path.read_text()):
            label = r["label"]
            if label in ("dtppo", "dtppo-noly"):
                algo, train = label, 1
            elif label.startswith(("dtppo-s", "dtppo-noly-s")):
                algo, train = label.rsplit("-s", 1)[0], int(label.rsplit("-s", 1)[1])
            else:
                continue
            metrics = {m: float(r[m]) for m in ("completion_pct", "time_in_system_min")}
            setting = Setting(scenario, 300, 0.0, 4)
            rows.append(ResultRow("table5", setting, algo, int(r["seed"]), train_seed=train,
                                  metrics=metrics))  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="gas_station_heavy")
    args = p.parse_args(argv)
    rows = rows_of(args.scenario)
    a = [r for r in rows if r.allocator == "dtppo"]
    b = [r for r in rows if r.allocator == "dtppo-noly"]
    if not a or not b:
        print(
            f"error: --scenario: no dtppo / dtppo-noly runs for '{args.scenario}'", file=sys.stderr
        )
        return 2
    for metric in ("completion_pct", "time_in_system_min"):
        hier = hierarchical_gap(a, b, metric)
        flat = gap_between(
            [r for r in a if r.train_seed == 1], [r for r in b if r.train_seed == 1], metric
        )
        print(f"{metric}: {hier.text() if hier else 'n/a'}")
        print(f"  training seed 1 only: {flat.text() if flat else 'n/a'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
