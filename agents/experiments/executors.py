"""The experiments' executors: they run jobs (:func:`run_job`) and yield their results.

:class:`InlineExecutor` runs them here, in order; :class:`LocalExecutor` on a process pool
(:class:`agents.pool.TaskPool` of spawned processes, so the job function is a top-level
function of this module and its argument plain data; a worker that dies is a
:class:`agents.pool.WorkerError` naming it); :class:`RayExecutor` as Ray tasks. Workers run
torch with one thread, so a learned policy's arithmetic is the same in every worker. Results
are returned as JSON text and everything downstream is built from the JSON, so the CSV is
byte-identical whichever executor ran a job and whether it came from the cache.
"""

from __future__ import annotations

import json
import os
import signal
import sys
from collections.abc import Iterator, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any, Protocol

from agents.experiments.keys import file_sha256, flatten_metrics
from agents.pool import TaskPool
from desim.scenario import Scenario

__all__ = [
    "Executor",
    "InlineExecutor",
    "LocalExecutor",
    "RayExecutor",
    "one_torch_thread",
    "run_job",
]

Payload = dict[str, Any]


# ----------------------------------------------------------------------------- worker side
def _init_worker() -> None:
    """Pool initializer: one BLAS / OpenMP thread per worker (before torch is imported), and
    Ctrl+C left to the parent (a worker that took it would print its own traceback; the
    parent stops the workers and says once that the sweep resumes)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _init_threads()


def _init_threads() -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def one_torch_thread() -> None:
    """If torch has been imported (by a learned policy), make it use one thread."""
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != 1:
        torch.set_num_threads(1)


@lru_cache(maxsize=8)
def _resolved(scenario_json: str) -> tuple[Scenario, Any]:
    """Scenario and station of a payload, built once per worker process."""
    from desim.station import build_station

    scenario = Scenario.model_validate(json.loads(scenario_json))
    return scenario, build_station(scenario)


def _eval(payload: Payload) -> dict[str, Any]:
    """One seeded run of one allocator (:func:`agents.evaluate.run_seed`); its flattened
    metrics."""
    from agents.evaluate import run_seed

    scenario, station = _resolved(payload["scenario"])
    if payload["checkpoint"]:
        from agents.learned_policy import LearnedPolicy

        policy: Any = LearnedPolicy(payload["checkpoint"], scenario)
    else:
        import agents.registry  # noqa: F401 - registers every allocator of agents
        from desim.policy import make_policy

        policy = make_policy(payload["allocator"], scenario)
    one_torch_thread()
    sim = run_seed(scenario, policy, int(payload["seed"]), station=station)
    return {"key": payload["key"], "metrics": flatten_metrics(sim.metrics().as_row())}


def _train(payload: Payload) -> dict[str, Any]:
    """One training run through :func:`agents.train.train` on the setting's scenario and
    overrides; the checkpoint lands in ``<dir>/run/policy.pt``."""
    from agents.train import train, train_args
    from desim.errors import PolicyError, ScenarioError

    folder = Path(payload["dir"])
    kinds = {"horizon_slots": int, "rate": float, "robots": int, "total_steps": int}
    given = {name: kind(payload[name]) for name, kind in kinds.items() if payload[name] is not None}
    try:
        args = train_args(
            payload["algo"],
            scenario=payload["scenario"],
            seed=int(payload["train_seed"]),
            out=str(folder / "run"),
            progress=False,
            **given,
        )
        train(payload["algo"], args)
    except (ScenarioError, PolicyError, ValueError) as err:
        raise RuntimeError(
            f"training {payload['algo']} seed {payload['train_seed']} failed: {err}"
        ) from None
    one_torch_thread()
    checkpoint = folder / "run" / "policy.pt"
    if not checkpoint.is_file():
        raise RuntimeError(
            f"training {payload['algo']} seed {payload['train_seed']} failed: no {checkpoint}"
        )
    return {"key": payload["key"], "sha256": file_sha256(checkpoint)}


def run_job(payload: Payload) -> str:
    """Run one job (spawn-safe: top-level, plain-data argument); returns its record as JSON."""
    result = _train(payload) if payload["kind"] == "train" else _eval(payload)
    return json.dumps(result, sort_keys=True)


# ----------------------------------------------------------------------------- executors
class Executor(Protocol):
    """Runs payloads through :func:`run_job`, yielding (payload, JSON result) as they finish."""

    name: str

    def run(self, payloads: Sequence[Payload]) -> Iterator[tuple[Payload, str]]:
        """Run the jobs of ``payloads``; yield each with its result text as it finishes."""


class InlineExecutor:
    """Runs every job in this process, in order (for tests and debugging; sets torch to one
    thread here too, as the workers do)."""

    name = "inline"

    def __enter__(self) -> InlineExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def run(self, payloads: Sequence[Payload]) -> Iterator[tuple[Payload, str]]:
        """Run the jobs one after another in this process, in the order given."""
        for payload in payloads:
            yield payload, run_job(payload)


class LocalExecutor:
    """A process pool of ``workers`` spawned processes, started on first use and kept for the
    executor's ``with`` block (training and evaluation share it); ``workers=0`` runs the jobs
    one after the other in this process (the same bytes: every job is seeded)."""

    name = "local"

    def __init__(self, workers: int | None = None):
        self.workers = (os.cpu_count() or 1) if workers is None else max(0, workers)
        self._pool: TaskPool | None = None

    def __enter__(self) -> LocalExecutor:
        return self

    def __exit__(self, kind: object, *exc: object) -> None:
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        # Ctrl+C: stop now (running jobs are lost, finished ones cached)
        pool.close(now=kind is KeyboardInterrupt)

    @property
    def worker_pids(self) -> list[int]:
        """The live worker processes' ids (none before the first job or without workers)."""
        return self._pool.pids if self._pool is not None else []

    def run(self, payloads: Sequence[Payload]) -> Iterator[tuple[Payload, str]]:
        """Run the jobs on this machine's worker processes (in this process with no workers)."""
        if not payloads:
            return
        if self.workers == 0:
            _init_threads()
            for payload in sorted(payloads, key=lambda p: p["key"]):
                yield payload, run_job(payload)
            return
        if self._pool is None:
            self._pool = TaskPool(
                "experiment", run_job, self.workers, start="spawn", initializer=_init_worker
            )
        for i, text in self._pool.imap_unordered((p,) for p in payloads):
            yield payloads[i], text


class RayExecutor:
    """Ray tasks of one CPU each: a local Ray of ``workers`` CPUs (localhost only, no
    dashboard, no usage report), or the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None):
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.address = address
        self._started = False
        self._remote: Any = None

    def __enter__(self) -> RayExecutor:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        os.environ.setdefault("RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO", "0")
        import ray

        root = str(Path(__file__).resolve().parents[2])
        env = {
            "env_vars": {
                "PYTHONPATH": os.pathsep.join(
                    p for p in (root, os.environ.get("PYTHONPATH", "")) if p
                ),
                "OMP_NUM_THREADS": "1",
                "MKL_NUM_THREADS": "1",
                "RAY_USAGE_STATS_ENABLED": "0",
            }
        }
        if not ray.is_initialized():
            if self.address:
                ray.init(address=self.address, runtime_env=env, log_to_driver=False)
            else:
                ray.init(
                    num_cpus=self.workers,
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    runtime_env=env,
                    log_to_driver=False,
                    configure_logging=False,
                )
            self._started = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def run(self, payloads: Sequence[Payload]) -> Iterator[tuple[Payload, str]]:
        """Run the jobs as Ray tasks; yield each as it finishes."""
        import ray

        if self._remote is None:
            raise RuntimeError("RayExecutor.run outside 'with RayExecutor(...)'")
        pending = {self._remote.remote(p): p for p in payloads}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for ref in done:
                    payload = pending.pop(ref)
                    yield payload, ray.get(ref)
        finally:
            for ref in pending:
                ray.cancel(ref)
