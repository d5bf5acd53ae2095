"""Plot completion rate (and mean wait) against environment steps from training logs.

    python tools/plot_training.py OUT.png RUN_DIR [RUN_DIR ...]

Each RUN_DIR holds the ``log.csv`` of ``python -m agents.train``; its folder name is the label.
The completion rate is the mean over the last 8 finished training episodes (stochastic policy).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def main(argv: list[str]) -> int:
    out, runs = Path(argv[0]), [Path(a) for a in argv[1:]]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for run in runs:
        rows = [r for r in csv.DictReader((run / "log.csv").open()) if r.get("completion_pct")]
        steps = [float(r["global_step"]) for r in rows]
        ax1.plot(steps, [float(r["completion_pct"]) for r in rows], label=run.name)
        ax2.plot(steps, [float(r["mean_wait_min"]) for r in rows], label=run.name)
    ax1.set(
        xlabel="environment steps (decisions)",
        ylabel="completion rate (%)",
        title="training episodes",
    )
    ax2.set(xlabel="environment steps (decisions)", ylabel="mean waiting time (min)", yscale="log")
    ax1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
