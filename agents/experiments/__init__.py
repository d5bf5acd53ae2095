"""The paper's experiments, run as one seeded, cached sweep.

``python -m agents.experiments table3|table4|table5|fig8|fig9|all`` (see ``__main__``)
evaluates every allocator of each experiment over held-out seeds and writes ``results.csv``,
Markdown tables, figures and ``REPORT.md`` (our numbers beside the paper's, claim by claim).

- :mod:`agents.experiments.spec`: the settings and allocators of each experiment (data).
- :mod:`agents.experiments.runner`: job keys, the cache, local and Ray executors, the sweep.
- :mod:`agents.experiments.results`: results.csv and the paper's numbers as typed rows.
- :mod:`agents.experiments.stats`: per-seed means and paired gaps with 95% intervals.
- :mod:`agents.experiments.claims`: the paper's claims as data and the claim checker.
- :mod:`agents.experiments.render`: tables, figures and REPORT.md.
"""

from __future__ import annotations

from agents.experiments.claims import CLAIMS, ClaimSpec, check_claims
from agents.experiments.render import write_report
from agents.experiments.results import load_paper, load_results, read_results
from agents.experiments.runner import LocalExecutor, RayExecutor, SweepResult, run_sweep
from agents.experiments.spec import EXPERIMENT_NAMES, Options, experiment_spec

__all__ = [
    "CLAIMS",
    "EXPERIMENT_NAMES",
    "ClaimSpec",
    "LocalExecutor",
    "Options",
    "RayExecutor",
    "SweepResult",
    "check_claims",
    "experiment_spec",
    "load_paper",
    "load_results",
    "read_results",
    "run_sweep",
    "write_report",
]
