"""Jobs, their content keys, the on-disk cache, and the executors that run them.

A *job* is one seeded run of one allocator on one fully resolved scenario (an evaluation
job), or one training run of a learned allocator (a training job, with ``--retrain``). Every
job is independent of every other, so any executor may run them in any order and the results
are the same.

**Keys.** A job's key is the sha256 of a canonical JSON (sorted keys, no spaces) of what
decides its result: the resolved scenario (``Scenario.model_dump``), the allocator's name, the
sha256 of its checkpoint file if it is learned, the seed, and the software version: the
gastwin version with a digest of the Python sources of ``planning``, ``desim`` and ``agents``
(:func:`code_digest`; the report and the command line left out), so that no result is reused
after the code that made it changed. Two
choices where the issue was silent: the scenario's ``base_dir`` (where its TOML lay, a path
of this machine) and the station file's name are left out and the sha256 of the station file
(layout or map) is put in instead, so that keys do not depend on where gastwin is installed
but do change with the station's content; and a training job's key holds the algorithm,
training seed and step budget in place of a checkpoint.

**Cache.** A finished job is one JSON file ``<out>/cache/<key>.json`` (training jobs:
``<out>/cache/train/<key>.json`` beside the folder ``<key>/`` with the trained checkpoint),
written to a temporary file first and moved into place with :func:`os.replace`, so an
interrupted write never leaves a half entry. An entry that does not parse, or whose key or
fields are wrong, is recomputed with a warning on stderr. An interrupted sweep therefore
resumes where it stopped; jobs shared by experiments (Table 4 at T = 300, Table 5 and Fig. 8
at chi = 0.3 are the same runs) are computed once.

**Executors.** :class:`LocalExecutor`, a process pool (:class:`agents.pool.TaskPool` of
spawned processes, so the job function is a top-level function of this module and its argument
plain data; a worker that dies is a :class:`agents.pool.WorkerError` naming it), and
:class:`RayExecutor`.
Workers run torch with one thread, so a learned policy's arithmetic is the same in every
worker. Results are returned as JSON text and everything downstream is built from the JSON,
so the CSV is byte-identical whichever executor ran a job and whether it came from the cache.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import signal
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any, Protocol

from agents.experiments.spec import (
    EXPERIMENT_NAMES,
    LEARNED,
    Entry,
    Options,
    Setting,
    block_of,
    label_of,
    paper_method_of,
    plan_entries,
)
from agents.pool import TaskPool
from desim.atomic import replacing
from desim.scenario import Scenario

__all__ = [
    "Cache",
    "LocalExecutor",
    "RayExecutor",
    "SweepResult",
    "canonical_json",
    "eval_key",
    "flatten_metrics",
    "planned_keys",
    "run_job",
    "run_sweep",
    "scenario_identity",
    "software_version",
]

Payload = dict[str, Any]

#: rough relative cost of one run per slot, to start the long jobs first (no effect on results)
COST_HINT: dict[str, float] = {
    "dqn": 15.0,
    "routing": 8.0,
    "ddqn": 6.0,
    "ly": 5.0,
    "dtppo-noly": 3.0,
    "dtppo": 2.0,
    "drl": 2.0,
    "patrol": 2.0,
    "ga": 2.0,
}


#: the packages whose code decides a job's result (the report and the command line do not)
_RESULT_PACKAGES = ("planning", "desim", "agents")
_NOT_RESULTS = (
    "agents/experiments/__main__.py",
    "agents/experiments/claims.py",
    "agents/experiments/generalisation.py",
    "agents/experiments/render.py",
    "agents/experiments/results.py",
    "agents/experiments/stats.py",
)


@functools.cache
def code_digest() -> str:
    """sha256 (first 12 hex digits) of the Python sources that decide a job's result, so
    that a cached result is never reused after the code that made it changed (a version
    number alone does not move with every commit)."""
    root = Path(__file__).resolve().parents[2]
    digest = hashlib.sha256()
    for package in _RESULT_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if rel in _NOT_RESULTS:
                continue
            digest.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def software_version() -> str:
    """The installed gastwin version (importlib.metadata; '0+unknown' when not installed)
    with the :func:`code_digest` of its sources, e.g. ``0.1.0+code.3f2a9c01b7de``."""
    try:
        base = version("gastwin")
    except PackageNotFoundError:
        base = "0+unknown"
    return f"{base}+code.{code_digest()}"


def canonical_json(obj: Any) -> str:
    """Sorted keys, no whitespace, ASCII: the same text for the same data on any machine."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def sha256_text(text: str) -> str:
    """sha256 hex digest of a text's UTF-8 bytes."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def file_sha256(path: str | Path) -> str:
    """sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def station_file(scenario: Scenario) -> Path:
    """The layout or map file the scenario's station is read from."""
    spec = scenario.station
    if spec.layout is not None:
        return scenario.resolve(spec.layout, "layouts")
    return scenario.resolve(spec.map or "", "maps")


def scenario_identity(scenario: Scenario) -> dict[str, Any]:
    """What of a scenario enters a key: its dump without ``base_dir``, plus the station file's
    sha256 (see the module docstring)."""
    data = scenario.model_dump(mode="json")
    data["base_dir"] = ""
    data["policy"] = ""  # the default allocator: every job names its own
    for name in ("layout", "map"):  # named by content below, not by name or path
        if data["station"][name] is not None:
            data["station"][name] = "(file)"
    return {"scenario": data, "station_file_sha256": file_sha256(station_file(scenario))}


def eval_key(
    scenario: Scenario | dict[str, Any],
    allocator: str,
    checkpoint_sha256: str | None,
    seed: int,
    software: str,
    policy_params: dict[str, Any] | None = None,
) -> str:
    """The content key of one evaluation job (``scenario`` may be its
    :func:`scenario_identity`, computed once per setting; ``policy_params``: the allocator's
    parameters, part of the key when it has any)."""
    identity = scenario if isinstance(scenario, dict) else scenario_identity(scenario)
    job = {
        "job": "eval",
        **identity,
        "allocator": allocator,
        "checkpoint_sha256": checkpoint_sha256,
        "seed": seed,
        "gastwin": software,
    }
    if policy_params:
        job["policy_params"] = policy_params
    return sha256_text(canonical_json(job))


def train_key(
    scenario: Scenario, algo: str, train_seed: int, total_steps: int | None, software: str
) -> str:
    """The content key of one training job."""
    return sha256_text(
        canonical_json(
            {
                "job": "train",
                **scenario_identity(scenario),
                "algo": algo,
                "train_seed": train_seed,
                "total_steps": total_steps,
                "gastwin": software,
            }
        )
    )


def flatten_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """One flat column per metric: per-priority rates become ``completion_pct_by_priority_K``,
    the queue means ``mean_queue_K`` (K from 1); ``scenario``, ``seed`` and ``robots`` are
    left out (the row has them as setting fields)."""
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        if name in ("scenario", "seed", "robots"):
            continue
        if isinstance(value, dict):
            for sub, v in sorted(value.items(), key=lambda kv: str(kv[0])):
                out[f"{name}_{sub}"] = v
        elif isinstance(value, list | tuple):
            for i, v in enumerate(value, 1):
                out[f"{name}_{i}"] = v
        else:
            out[name] = value
    return out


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


# ----------------------------------------------------------------------------- cache
def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


class Cache:
    """One JSON file per finished job under ``root``, written atomically."""

    def __init__(self, root: Path, required: Sequence[str], warn: Callable[[str], None] = _warn):
        self.root = Path(root)
        self.required = tuple(required)
        self.warn = warn

    def path(self, key: str) -> Path:
        """Where the entry of ``key`` lives."""
        return self.root / f"{key}.json"

    def get(self, key: str) -> dict[str, Any] | None:
        """The record of ``key``, or None (missing; corrupt: warned about and removed)."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            record = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(record, dict) or record.get("key") != key:
                raise ValueError("wrong key")
            missing = [f for f in self.required if f not in record]
            if missing:
                raise ValueError(f"no field {missing[0]}")
        except (OSError, UnicodeDecodeError, ValueError) as err:
            self.warn(f"{path}: corrupt cache entry ({str(err)[:80]}), recomputing")
            with contextlib.suppress(OSError):
                path.unlink()
            return None
        return record

    def put(self, key: str, record: dict[str, Any]) -> None:
        """Write ``record`` as ``<key>.json``, whole or not at all (:func:`desim.atomic.replacing`)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with replacing(self.path(key)) as fh:
            fh.write(json.dumps(record, sort_keys=True, indent=1))
            fh.write("\n")


# ----------------------------------------------------------------------------- the sweep
@dataclass
class SweepResult:
    """What a sweep made: its rows (results.csv order) and how many jobs it ran."""

    rows: list[dict[str, Any]]
    computed: int = 0
    cached: int = 0
    trained: int = 0
    train_cached: int = 0
    unique: int = 0
    warnings: list[str] = field(default_factory=list)


def _progress(total: int, desc: str, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="job", file=sys.stderr, disable=not enabled)


_FITS: dict[tuple[str, str], Path] = {}  # (allocator, scenario JSON): the file that fits


def _shipped(algo: str, scenario: Scenario) -> Path:
    """The shipped checkpoint a learned allocator loads on this scenario, checked to fit
    (raises PolicyError naming the allocator when it does not)."""
    from agents.learned import load_shipped
    from desim.errors import PolicyError

    key = (algo, scenario.model_dump_json())
    try:
        if key not in _FITS:  # loading builds the network: once per allocator and scenario
            # the scenario's own file if it fits, else the generalist (agents.learned)
            _FITS[key] = load_shipped(algo, scenario)[0].path
    except PolicyError as err:
        raise PolicyError(f"allocator '{algo}' on scenario '{scenario.name}': {err}") from None
    return _FITS[key]


def check_allocators(names: Iterable[str]) -> None:
    """Raise PolicyError naming the first allocator that is not registered."""
    import agents.registry  # noqa: F401
    from desim.errors import PolicyError
    from desim.policy import available_policies

    known = available_policies()
    for name in names:
        if name not in known:
            raise PolicyError(f"allocator '{name}': unknown (have: {', '.join(known)})")


def _sort_key(row: dict[str, Any]) -> tuple[Any, ...]:
    train = row["train_seed"]
    return (
        EXPERIMENT_NAMES.index(row["experiment"]),
        row["_order"],
        -1 if train == "" else int(train),
        int(row["seed"]),
    )


def _eval_plan(
    entries: Sequence[Entry],
    scenarios: Mapping[Setting, Scenario],
    identities: Mapping[Setting, dict[str, Any]],
    checkpoints: Mapping[tuple[Setting, str, int | None], tuple[str, str, str]],
    software: str,
) -> tuple[list[str], dict[str, Payload], dict[tuple[Setting, str], tuple[str, str]]]:
    """Each entry's job key, one payload per distinct key, and the shipped checkpoints used
    (name, sha256) by (setting, allocator)."""
    shipped: dict[tuple[Setting, str], tuple[str, str]] = {}
    keys: list[str] = []
    payloads: dict[str, Payload] = {}
    scenario_json: dict[Setting, str] = {}
    for entry in entries:
        scenario = scenarios[entry.setting]
        checkpoint_path, checkpoint_sha = None, None
        if entry.train_seed is not None:
            checkpoint_path, _, checkpoint_sha = checkpoints[
                (entry.setting, entry.allocator, entry.train_seed)
            ]
        elif entry.allocator in LEARNED:
            if (entry.setting, entry.allocator) not in shipped:
                path = _shipped(entry.allocator, scenario)
                shipped[(entry.setting, entry.allocator)] = (path.name, file_sha256(path))
            checkpoint_sha = shipped[(entry.setting, entry.allocator)][1]
        key = eval_key(
            identities[entry.setting],
            entry.allocator,
            checkpoint_sha,
            entry.seed,
            software,
            _allocator_params(entry.allocator),
        )
        keys.append(key)
        if key not in payloads:
            if entry.setting not in scenario_json:
                scenario_json[entry.setting] = canonical_json(scenario.model_dump(mode="json"))
            payloads[key] = {
                "kind": "eval",
                "key": key,
                "scenario": scenario_json[entry.setting],
                "allocator": entry.allocator,
                "checkpoint": checkpoint_path,
                "seed": entry.seed,
                "_cost": COST_HINT.get(entry.allocator, 1.0) * scenario.horizon.horizon_slots,
            }
    return keys, payloads, shipped


def _allocator_params(name: str) -> dict[str, Any]:
    """The parameters (defaults) the registry gives allocator ``name`` (empty: none)."""
    import agents.registry  # noqa: F401 - registers every allocator of agents
    from desim.policy import available_policies

    info = available_policies().get(name)
    return info.parameters() if info is not None else {}


def _resolve_settings(
    entries: Sequence[Entry],
) -> tuple[dict[Setting, Scenario], dict[Setting, dict[str, Any]]]:
    scenarios: dict[Setting, Scenario] = {}
    identities: dict[Setting, dict[str, Any]] = {}
    for entry in entries:
        if entry.setting not in scenarios:
            scenarios[entry.setting] = entry.setting.resolve()
            identities[entry.setting] = scenario_identity(scenarios[entry.setting])
    return scenarios, identities


def planned_keys(options: Options) -> list[tuple[Entry, str]]:
    """Every row's evaluation-job key, without running anything (not with ``retrain``, whose
    keys depend on the checkpoints that training makes)."""
    if options.retrain:
        raise ValueError("planned_keys: the keys of retrained allocators exist only after training")
    entries = plan_entries(options)
    check_allocators(sorted({e.allocator for e in entries}))
    scenarios, identities = _resolve_settings(entries)
    keys, _, _ = _eval_plan(entries, scenarios, identities, {}, software_version())
    return list(zip(entries, keys, strict=True))


def run_sweep(
    options: Options,
    out: Path,
    executor: Executor,
    *,
    progress: bool = True,
    warn: Callable[[str], None] = _warn,
) -> SweepResult:
    """Plan every job of ``options``, run those not in ``out/cache``, return the rows."""
    out = Path(out)
    software = software_version()
    entries = plan_entries(options)
    check_allocators(sorted({e.allocator for e in entries}))
    scenarios, identities = _resolve_settings(entries)
    result = SweepResult(rows=[])

    def warn_and_keep(message: str) -> None:
        result.warnings.append(message)
        warn(message)

    cache = Cache(out / "cache", ("metrics",), warn_and_keep)
    train_cache = Cache(out / "cache" / "train", ("sha256", "checkpoint"), warn_and_keep)

    # training (with --retrain): one job per (setting, learned allocator, training seed)
    checkpoints: dict[tuple[Setting, str, int | None], tuple[str, str, str]] = {}
    if options.retrain:
        todo: dict[str, Payload] = {}
        wanted: dict[tuple[Setting, str, int], str] = {}  # trained entries only
        for entry in entries:
            if entry.train_seed is None:
                continue
            ident = (entry.setting, entry.allocator, entry.train_seed)
            if ident in wanted:
                continue
            scenario = scenarios[entry.setting]
            key = train_key(
                scenario, entry.allocator, entry.train_seed, options.total_steps, software
            )
            wanted[ident] = key
            record = train_cache.get(key)
            if record is not None and not _checkpoint_ok(out / "cache", record):
                warn_and_keep(
                    f"{train_cache.path(key)}: its checkpoint is missing or changed, retraining"
                )
                record = None
            if record is not None or key in todo:
                continue
            folder = out / "cache" / "train" / key
            shutil.rmtree(folder, ignore_errors=True)  # what an interrupted training left
            folder.mkdir(parents=True)
            todo[key] = {
                "kind": "train",
                "key": key,
                "algo": entry.allocator,
                "train_seed": entry.train_seed,
                "total_steps": options.total_steps,
                "dir": str(folder),
                "scenario": entry.setting.scenario,
                "horizon_slots": entry.setting.horizon_slots,
                "rate": entry.setting.rate,
                "robots": entry.setting.robots,
            }
        result.train_cached = len(set(wanted.values())) - len(todo)
        bar = _progress(len(todo), "training", progress)
        for payload, text in executor.run(list(todo.values())):
            done = json.loads(text)
            train_cache.put(
                payload["key"],
                {
                    "key": payload["key"],
                    "algo": payload["algo"],
                    "train_seed": payload["train_seed"],
                    "total_steps": payload["total_steps"],
                    "checkpoint": f"train/{payload['key']}/run/policy.pt",
                    "sha256": done["sha256"],
                },
            )
            result.trained += 1
            bar.update(1)
        bar.close()
        for ident, key in wanted.items():
            record = train_cache.get(key)
            assert record is not None
            rel = f"cache/{record['checkpoint']}"
            checkpoints[ident] = (str((out / rel).resolve()), rel, record["sha256"])

    # evaluation: one job per (setting, allocator, checkpoint, seed); shared ones once
    keys, payloads, shipped = _eval_plan(entries, scenarios, identities, checkpoints, software)
    records: dict[str, dict[str, Any]] = {}
    for key in payloads:
        record = cache.get(key)
        if record is not None:
            records[key] = record
    todo_eval = sorted(
        (p for k, p in payloads.items() if k not in records), key=lambda p: (-p["_cost"], p["key"])
    )
    result.unique, result.cached = len(payloads), len(records)
    bar = _progress(len(todo_eval), "evaluation", progress)
    for payload, text in executor.run(todo_eval):
        record = json.loads(text)
        cache.put(payload["key"], record)
        records[payload["key"]] = json.loads(json.dumps(record, sort_keys=True))
        result.computed += 1
        bar.update(1)
    bar.close()

    for entry, key in zip(entries, keys, strict=True):
        scenario = scenarios[entry.setting]
        if entry.train_seed is not None:
            checkpoint = checkpoints[(entry.setting, entry.allocator, entry.train_seed)][1]
        elif entry.allocator in LEARNED:
            checkpoint = shipped[(entry.setting, entry.allocator)][0]
        else:
            checkpoint = ""
        row: dict[str, Any] = {
            "experiment": entry.experiment,
            "scenario": scenario.name,
            "horizon_slots": scenario.horizon.horizon_slots,
            "rate": scenario.tasks.routine_rate_per_min,
            "robots": scenario.robots.count,
            "allocator": entry.allocator,
            "label": label_of(entry.experiment, entry.allocator),
            "block": block_of(entry.experiment, entry.allocator),
            "paper_method": paper_method_of(entry.experiment, entry.allocator),
            "train_seed": "" if entry.train_seed is None else entry.train_seed,
            "checkpoint": checkpoint,
            "seed": entry.seed,
            **records[key]["metrics"],
            "gastwin_version": software,
            "key": key,
            "_order": entry.order,
        }
        result.rows.append(row)
    result.rows.sort(key=_sort_key)
    for row in result.rows:
        del row["_order"]
    return result


def _checkpoint_ok(cache_root: Path, record: dict[str, Any]) -> bool:
    path = cache_root / str(record["checkpoint"])
    return path.is_file() and file_sha256(path) == record["sha256"]
