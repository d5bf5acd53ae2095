"""One evaluation run with its decisions timed: the job of ``generalisation`` (spawn-safe).

A separate module from :mod:`agents.experiments.generalisation` on purpose: this code decides a
cached record, so it is among the module sources a record lists (``modules``:
:func:`agents.experiments.keys.loaded_sources`, taken when the run has finished, so every
module the run imported is in it); the planning and the report are not.
"""

from __future__ import annotations

import json
import re
import time
from typing import Any

import numpy as np

__all__ = ["Timed", "run_timed"]


class Timed:
    """A policy whose ``act`` calls are timed in CPU seconds of this process."""

    def __init__(self, policy: Any):
        self.policy = policy
        self.cpu_s: list[float] = []

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self.policy.reset(seed)

    def act(self, decision: Any) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        t0 = time.process_time()
        action = self.policy.act(decision)
        self.cpu_s.append(time.process_time() - t0)
        return action


def run_timed(payload: dict[str, Any]) -> str:
    """One seeded run of ``payload``'s allocator (or checkpoint) on its scenario: the
    flattened metrics and the CPU milliseconds per decision (p50, p95), as JSON text; an
    allocator that cannot run on the scenario gives ``error`` (its first line) and no
    metrics; either way ``modules``, the sha256 of every project module loaded here."""
    from agents.checkpoints import CheckpointError
    from agents.evaluate import run_seed
    from agents.experiments.executors import _resolved, one_torch_thread
    from agents.experiments.keys import flatten_metrics, loaded_sources
    from desim.errors import PolicyError

    loaded_sources()  # hash what is loaded already, before the run (see its docstring)
    scenario, station = _resolved(payload["scenario"])
    try:
        if payload["checkpoint"]:
            from agents.learned_policy import LearnedPolicy

            policy: Any = LearnedPolicy(payload["checkpoint"], scenario)
        else:
            import agents.registry  # noqa: F401 - registers every allocator of agents
            from desim.policy import make_policy

            policy = make_policy(payload["allocator"], scenario)
        one_torch_thread()
        timed = Timed(policy)
        start = time.process_time()
        sim = run_seed(scenario, timed, int(payload["seed"]), station=station)
    except (PolicyError, CheckpointError, ValueError) as err:
        # the allocator cannot run here (a network made for other shapes): a result too
        text = str(err).splitlines()[0] if str(err) else type(err).__name__
        # file names, not this machine's paths
        message = re.sub(r"(?:[A-Za-z]:)?[\\/][^\s:'\"]*[\\/]", "", text)[:200]
        record = {"key": payload["key"], "metrics": {}, "error": message}
        return json.dumps({**record, "modules": loaded_sources()}, sort_keys=True)
    ms = np.asarray(timed.cpu_s, dtype=float) * 1000.0
    timing = {
        "decisions": int(ms.size),
        "p50_ms": float(np.percentile(ms, 50)) if ms.size else 0.0,
        "p95_ms": float(np.percentile(ms, 95)) if ms.size else 0.0,
        "run_cpu_s": time.process_time() - start,
    }
    record = {
        "key": payload["key"],
        "metrics": flatten_metrics(sim.metrics().as_row()),
        "timing": timing,
        "modules": loaded_sources(),
    }
    return json.dumps(record, sort_keys=True)
