"""The paper's experiments, run as one seeded, cached sweep.

``python -m agents.experiments table3|table4|table5|fig8|fig9|all`` (see ``__main__``)
evaluates every allocator of each experiment over held-out seeds and writes ``results.csv``,
Markdown tables, figures and ``REPORT.md`` (our numbers beside the paper's, claim by claim).

- :mod:`agents.experiments.spec`: the settings and allocators of each experiment (data).
- :mod:`agents.experiments.runner`: job keys, the cache, local and Ray executors, the sweep.
- :mod:`agents.experiments.report`: CSV, tables, figures, the claim checker, REPORT.md.
"""

from __future__ import annotations

from agents.experiments.report import check_claims, load_paper, read_results, write_report
from agents.experiments.runner import LocalExecutor, RayExecutor, SweepResult, run_sweep
from agents.experiments.spec import EXPERIMENT_NAMES, Options, experiment_spec

__all__ = [
    "EXPERIMENT_NAMES",
    "LocalExecutor",
    "Options",
    "RayExecutor",
    "SweepResult",
    "check_claims",
    "experiment_spec",
    "load_paper",
    "read_results",
    "run_sweep",
    "write_report",
]
