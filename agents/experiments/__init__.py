"""The paper's experiments, run as one seeded, cached sweep.

``python -m agents.experiments table3|table4|table5|fig8|fig9|all`` (see ``__main__``)
evaluates every allocator of each experiment over held-out seeds and writes ``results.csv``,
Markdown tables, figures and ``REPORT.md`` (our numbers beside the paper's, claim by claim).

- :mod:`agents.experiments.spec`: the settings and allocators of each experiment (data).
- :mod:`agents.experiments.keys`: the jobs' content keys.
- :mod:`agents.experiments.cache`: the on-disk cache of finished jobs.
- :mod:`agents.experiments.executors`: the jobs and the inline, local and Ray executors.
- :mod:`agents.experiments.runner`: the sweep: plan, run what is not cached, the rows.
- :mod:`agents.experiments.results`: results.csv and the paper's numbers as typed rows.
- :mod:`agents.experiments.stats`: per-seed means and paired gaps with 95% intervals.
- :mod:`agents.experiments.claims`: the paper's claims as data and the claim checker.
- :mod:`agents.experiments.render`: tables, figures and REPORT.md.
"""

from __future__ import annotations

from agents.experiments.claims import CLAIMS, ClaimSpec, check_claims
from agents.experiments.executors import LocalExecutor, RayExecutor
from agents.experiments.render import write_report
from agents.experiments.results import load_paper, load_results, read_results
from agents.experiments.runner import SweepResult, run_sweep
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
