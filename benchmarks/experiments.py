"""Experiment sweep: the speed-up of 2 local workers over 1 on the same fixed set of jobs.

Run from the repository root::

    python benchmarks/experiments.py [--quick] [--seeds 40] [--scenario gas_station]

The jobs are Table 5 of ``python -m agents.experiments`` (random, ly, dtppo-noly, dtppo on
``gas_station`` at T = 300, ``--seeds`` evaluation seeds from 100: 160 runs by default), run
through :func:`agents.experiments.run_sweep` with a :class:`LocalExecutor` of 1 worker and
then of 2, each into a fresh cache folder, so both compute every job (worker start-up
included: it is part of what a sweep costs). Printed per worker count: wall time, CPU time
(this process plus its finished workers, ``resource.getrusage``), and whether the two sweeps
wrote byte-identical results.csv. Target: a speed-up of at least 1.7x on 2 CPUs. Final line:
``ratio: <wall time with 1 worker / wall time with 2>``. ``--quick``: 2 seeds at T = 60.

Why 40 seeds by default: a Table 5 run takes 0.05-0.3 s of CPU, so 10 seeds are about 6 s of
work, and each spawned worker first spends 2-3 s importing desim, the allocators and torch.
That start-up is paid in parallel but not divided, which caps 10 seeds at about 1.5x; a real
sweep (``all``: some 1,200 distinct runs) is far from that regime. ``--seeds 10`` shows it.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import machine_line  # noqa: E402 - benchmarks/ is sys.path[0] of this script

from agents.experiments import LocalExecutor, Options, run_sweep  # noqa: E402
from agents.experiments.report import write_results_csv  # noqa: E402


def _cpu() -> float:
    """CPU seconds of this process and of its children that have finished."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _sweep(options: Options, workers: int, folder: Path) -> tuple[float, float, int, bytes]:
    """Wall and CPU seconds of one sweep from an empty cache, the job count, the CSV bytes."""
    wall, cpu = time.perf_counter(), _cpu()
    with LocalExecutor(workers) as executor:
        result = run_sweep(options, folder, executor, progress=False)
    wall, cpu = time.perf_counter() - wall, _cpu() - cpu
    write_results_csv(result.rows, folder / "results.csv")
    return wall, cpu, result.computed, (folder / "results.csv").read_bytes()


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
    times = {}
    csv_bytes = {}
    with tempfile.TemporaryDirectory(prefix="bench-experiments-") as tmp:
        for workers in (1, 2):
            wall, cpu, jobs, data = _sweep(options, workers, Path(tmp) / f"w{workers}")
            times[workers], csv_bytes[workers] = wall, data
            print(
                f"{workers} worker{'s' if workers > 1 else ''}: {jobs} jobs in {wall:.2f} s wall, "
                f"{cpu:.2f} s CPU ({jobs / wall:.2f} jobs/s)"
            )
    ratio = times[1] / times[2]
    print(f"speed-up of 2 workers over 1: {ratio:.2f}x (target >= 1.7x)")
    print(f"same results.csv bytes: {'yes' if csv_bytes[1] == csv_bytes[2] else 'NO'}")
    print(f"ratio: {ratio:.3f}")
    return 0 if csv_bytes[1] == csv_bytes[2] else 1


if __name__ == "__main__":
    raise SystemExit(main())
