"""Experiment sweep: the speed-up of 2 local workers over 1 on the same fixed set of jobs.

Run from the repository root::

    python benchmarks/experiments.py [--quick] [--seeds 40] [--scenario gas_station]

The jobs are Table 5 of ``python -m agents.experiments`` (random, ly, dtppo-noly, dtppo on
``gas_station`` at T = 300, ``--seeds`` evaluation seeds from 100: 160 runs by default), run
through :func:`agents.experiments.run_sweep` with a :class:`LocalExecutor` of 1 worker and
then of 2, each into a fresh cache folder, so both compute every job (worker start-up
included: it is part of what a sweep costs). Printed per worker count: wall time, CPU time
(this process plus its finished workers, ``resource.getrusage``), the CPU time of this process
plus its busiest worker (``/proc``), and whether the two sweeps wrote byte-identical
results.csv. On a shared machine the wall-time ratio measures the load as much as the code,
so a second figure divides the 1-worker CPU time by that critical path: the speed-up two
free CPUs would give. Target: a speed-up of at least 1.7x on 2 CPUs. Final line:
``ratio: <wall time with 1 worker / wall time with 2>``. ``--quick``: 2 seeds at T = 60.

Why 40 seeds by default: a Table 5 run takes 0.05-0.3 s of CPU, so 10 seeds are about 6 s of
work, and each spawned worker first spends 2-3 s importing desim, the allocators and torch.
That start-up is paid in parallel but not divided, which caps 10 seeds at about 1.5x; a real
sweep (``all``: some 1,200 distinct runs) is far from that regime. ``--seeds 10`` shows it.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from agents.experiments import LocalExecutor, Options, run_sweep  # noqa: E402
from agents.experiments.results import write_results_csv  # noqa: E402


def _cpu() -> float:
    """CPU seconds of this process and of its children that have finished."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _own_cpu() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    return own.ru_utime + own.ru_stime


def _worker_cpu(executor: LocalExecutor) -> list[float]:
    """CPU seconds of each live pool worker (Linux /proc; empty where unavailable)."""
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out = []
    for pid in executor.worker_pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out.append((int(fields[11]) + int(fields[12])) / tick)  # utime + stime
    return out


@dataclass
class Timing:
    """One sweep from an empty cache."""

    wall: float  # seconds
    cpu: float  # CPU seconds, this process and its workers
    critical: float  # CPU seconds of this process plus its busiest worker
    jobs: int
    csv: bytes


def _sweep(options: Options, workers: int, folder: Path) -> Timing:
    """Time one sweep from an empty cache and keep its results.csv bytes."""
    wall, cpu, own = time.perf_counter(), _cpu(), _own_cpu()
    with LocalExecutor(workers) as executor:
        result = run_sweep(options, folder, executor, progress=False)
        per_worker = _worker_cpu(executor)
    wall, cpu, own = time.perf_counter() - wall, _cpu() - cpu, _own_cpu() - own
    critical = own + max(per_worker) if per_worker else math.nan
    write_results_csv(result.rows, folder / "results.csv")
    return Timing(wall, cpu, critical, result.computed, (folder / "results.csv").read_bytes())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2 seeds, T = 60 (a smoke run)")
    p.add_argument("--seeds", type=int, default=None, help="evaluation seeds (default 40)")
    p.add_argument("--scenario", default="gas_station")
    a = p.parse_args()
    count = a.seeds or (2 if a.quick else 40)
    options = Options(
        experiments=("table5",),
        seeds=tuple(range(100, 100 + count)),
        quick=a.quick,
        scenario=None if a.scenario == "gas_station" else a.scenario,
        regime="default",  # the measured figures are the default regime's Table 5
    )
    # what the sweep's planning imports in this process: imported here, so that the first
    # (1-worker) sweep does not pay it and the second get it free
    import torch

    import agents.checkpoints
    import agents.env
    import agents.registry  # noqa: F401

    print(machine_line(f"torch {torch.__version__}"))
    horizon = "T = 60" if a.quick else "T = 300"
    print(f"jobs: table5 on {a.scenario} ({horizon}), seeds 100-{99 + count}, fresh caches")
    runs: dict[int, Timing] = {}
    with tempfile.TemporaryDirectory(prefix="bench-experiments-") as tmp:
        for workers in (1, 2):
            t = runs[workers] = _sweep(options, workers, Path(tmp) / f"w{workers}")
            print(
                f"{workers} worker{'s' if workers > 1 else ''}: {t.jobs} jobs in {t.wall:.2f} s "
                f"wall, {t.cpu:.2f} s CPU ({t.jobs / t.wall:.2f} jobs/s); this process + its "
                f"busiest worker: {t.critical:.2f} CPU s"
            )
    ratio = runs[1].wall / runs[2].wall
    print(f"speed-up of 2 workers over 1: {ratio:.2f}x wall time (target >= 1.7x)")
    print(
        "CPU critical-path speed-up (1-worker CPU / this process + busiest worker with 2; what "
        f"2 free CPUs would give): {runs[1].cpu / runs[2].critical:.2f}x"
    )
    same = runs[1].csv == runs[2].csv
    print(f"same results.csv bytes: {'yes' if same else 'NO'}")
    print(f"ratio: {ratio:.3f}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
