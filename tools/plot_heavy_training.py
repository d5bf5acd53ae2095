"""The training curve of a heavy-regime checkpoint: imitation rounds, then PPO iterations.

    python tools/plot_heavy_training.py runs/heavy gas_station_heavy 1 docs/results/training_curve_gas_station_heavy.png

Reads the logs that ``tools/train_heavy.sh`` leaves in its output folder (``imit-a-*``,
``imit-b-*`` and ``dtppo-*`` ``log.csv`` and ``.done`` wall times) and plots, against wall
time, the completion rate of the training episodes (each on its own drawn variant, so the
curve is noisy by design) and the imitation accuracy on the aggregated data set.
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path as FsPath

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _rows(path: FsPath) -> list[dict[str, float]]:
    with path.open() as fh:
        return [
            {k: float(v) if v else float("nan") for k, v in r.items()} for r in csv.DictReader(fh)
        ]


def main() -> int:
    out_dir, scenario, seed, png = FsPath(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
    stages = [
        f"imit-a-{scenario}-s{seed}",
        f"imit-b-{scenario}-s{seed}",
        f"dtppo-{scenario}-s{seed}",
    ]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax2 = ax.twinx()
    offset = 0.0
    for stage in stages:
        rows = _rows(out_dir / stage / "log.csv")
        wall = float((out_dir / f"{stage}.done").read_text().strip())
        if stage.startswith("imit"):
            t = [offset + r["seconds"] for r in rows]
            ax.plot(t, [r["episode_completion_pct"] for r in rows], "o-", color="tab:blue")
            ax2.plot(t, [100 * r["train_accuracy"] for r in rows], "s--", color="tab:orange")
        else:
            t = [offset + r["seconds"] for r in rows]
            ax.plot(t, [r["completion_pct"] for r in rows], "-", color="tab:blue")
        ax.axvline(offset + wall, color="grey", lw=0.5)
        ax.text(offset + 5, 101, stage.split(f"-{scenario}")[0], fontsize=8)
        offset += wall
    ax.set_xlabel("wall time (s), stages one after another")
    ax.set_ylabel("completion of training episodes (%)", color="tab:blue")
    ax2.set_ylabel("imitation accuracy on its data set (%)", color="tab:orange")
    ax.set_ylim(60, 104)
    ax2.set_ylim(60, 104)
    ax.set_title(f"{scenario}, training seed {seed}: {offset / 60:.1f} min in all")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    print(f"wrote {png} ({offset:.0f} s of training)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
