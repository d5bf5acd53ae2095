#!/usr/bin/env python3
"""The generalist's training curve from its run folder (``log.csv`` of agents.generalist).

    python tools/plot_generalist.py runs/generalist-s1 docs/results/training_curve_generalist.png

Left: the masked cross-entropy of every fitting epoch (the epochs of each DAgger round one
after another, a line where a round's new data arrives). Right, per round: the accuracy on
all data so far after the fit, and the agreement of the student with the teacher on the
decisions of the round's own episodes (before that round's fit; round 0 follows the teacher).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: plot_generalist.py RUN_DIR OUT.png", file=sys.stderr)
        return 2
    run, out = Path(argv[0]), Path(argv[1])
    rows = list(csv.DictReader((run / "log.csv").open()))
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    x = 0
    for r in rows:
        losses = [float(v) for v in r["losses"].split()]
        xs = list(range(x + 1, x + len(losses) + 1))
        left.plot(xs, losses, "o-", color="tab:blue", ms=3)
        left.axvline(x + 0.5, color="0.8", lw=0.8)
        left.text(
            x + 0.7,
            0.97,
            f"round {r['round']}\n{int(r['samples']):,} samples",
            fontsize=8,
            va="top",
            transform=left.get_xaxis_transform(),
        )
        x += len(losses)
    left.set_xlabel("fitting epoch (all rounds)")
    left.set_ylabel("masked cross-entropy")
    left.set_title("imitation loss")
    rounds = [int(r["round"]) for r in rows]
    right.plot(
        rounds,
        [float(r["train_accuracy"]) for r in rows],
        "o-",
        label="accuracy after fit (all data)",
    )
    right.plot(
        rounds, [float(r["agreement"]) for r in rows], "s--", label="agreement on its own episodes"
    )
    right.set_xticks(rounds)
    right.set_xlabel("DAgger round")
    right.set_ylabel("share of decisions")
    right.set_title("student vs teacher")
    right.legend(loc="lower right", fontsize=8)
    total = float(rows[-1]["seconds"])
    fig.suptitle(f"generalist ({run.name}): {total / 60:.1f} min of training", fontsize=10)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
