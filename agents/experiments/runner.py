"""The experiments' sweep: plan every job of the options, run those not cached, make the rows.

Every job is independent of every other (:mod:`agents.experiments.keys`), so any executor
(:mod:`agents.experiments.executors`) may run them in any order and the rows are the same;
finished jobs are kept in the cache (:mod:`agents.experiments.cache`), so an interrupted sweep
resumes where it stopped and jobs shared by experiments (Table 4 at T = 300, Table 5 and Fig. 8
at chi = 0.3 are the same runs) are computed once.
"""

from __future__ import annotations

import json
import shutil
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.experiments.cache import Cache, _warn
from agents.experiments.executors import Executor, Payload
from agents.experiments.executors import _init_worker as _init_worker  # see below
from agents.experiments.keys import (
    canonical_json,
    eval_key,
    file_sha256,
    scenario_identity,
    software_version,
    train_key,
)
from agents.experiments.keys import code_digest as code_digest  # see below
from agents.experiments.keys import sha256_text as sha256_text  # see below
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
from desim.scenario import Scenario

__all__ = ["SweepResult", "check_allocators", "planned_keys", "run_sweep"]

# ``_init_worker``, ``code_digest`` and ``sha256_text`` (and the keys and cache above) are
# also importable from here for agents/experiments/generalisation.py, which another branch is
# changing while this module is split; it may import them from their own modules instead.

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
    from agents.shipped import load_shipped
    from desim.errors import PolicyError

    key = (algo, scenario.model_dump_json())
    try:
        if key not in _FITS:  # loading builds the network: once per allocator and scenario
            # the scenario's own file if it fits, else the generalist (agents.shipped)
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


@dataclass
class _Sweep:
    """What every stage of one sweep shares: its folder, software version, executor, progress
    switch, the result it fills and the warnings it keeps."""

    out: Path
    software: str
    executor: Executor
    progress: bool
    result: SweepResult
    warn: Callable[[str], None]

    def keep_warning(self, message: str) -> None:
        """Warn and keep the message in the result."""
        self.result.warnings.append(message)
        self.warn(message)

    def cache(self, *under: str, required: Sequence[str]) -> Cache:
        """The cache below ``out/cache`` (``under``: a sub-folder), warning through the sweep."""
        return Cache(self.out.joinpath("cache", *under), required, self.keep_warning)

    def run(self, payloads: Sequence[Payload], desc: str) -> Iterable[tuple[Payload, Any]]:
        """The executor's results of ``payloads`` (parsed), with a progress bar."""
        bar = _progress(len(payloads), desc, self.progress)
        for payload, text in self.executor.run(payloads):
            yield payload, json.loads(text)
            bar.update(1)
        bar.close()


Trained = dict[tuple[Setting, str, int | None], tuple[str, str, str]]


def run_sweep(
    options: Options,
    out: Path,
    executor: Executor,
    *,
    progress: bool = True,
    warn: Callable[[str], None] = _warn,
) -> SweepResult:
    """Plan every job of ``options``, run those not in ``out/cache``, return the rows."""
    entries = plan_entries(options)
    check_allocators(sorted({e.allocator for e in entries}))
    scenarios, identities = _resolve_settings(entries)
    sweep = _Sweep(Path(out), software_version(), executor, progress, SweepResult(rows=[]), warn)
    # training (with --retrain): one job per (setting, learned allocator, training seed)
    checkpoints = _train_all(sweep, options, entries, scenarios) if options.retrain else {}
    # evaluation: one job per (setting, allocator, checkpoint, seed); shared ones once
    keys, payloads, shipped = _eval_plan(
        entries, scenarios, identities, checkpoints, sweep.software
    )
    records = _evaluate_all(sweep, payloads)
    rows = [
        _row(entry, key, scenarios[entry.setting], records[key], sweep.software)
        | {"checkpoint": _checkpoint_of(entry, checkpoints, shipped)}
        for entry, key in zip(entries, keys, strict=True)
    ]
    rows.sort(key=_sort_key)
    for row in rows:
        del row["_order"]
    sweep.result.rows = rows
    return sweep.result


def _train_payload(entry: Entry, key: str, folder: Path, total_steps: int | None) -> Payload:
    """The training job of ``entry`` (its checkpoint lands below ``folder``)."""
    return {
        "kind": "train",
        "key": key,
        "algo": entry.allocator,
        "train_seed": entry.train_seed,
        "total_steps": total_steps,
        "dir": str(folder),
        "scenario": entry.setting.scenario,
        "horizon_slots": entry.setting.horizon_slots,
        "rate": entry.setting.rate,
        "robots": entry.setting.robots,
    }


def _train_all(
    sweep: _Sweep, options: Options, entries: Sequence[Entry], scenarios: Mapping[Setting, Scenario]
) -> Trained:
    """Train what the cache does not hold; every trained entry's checkpoint (absolute path,
    path under ``out``, sha256)."""
    train_cache = sweep.cache("train", required=("sha256", "checkpoint"))
    todo: dict[str, Payload] = {}
    wanted: dict[tuple[Setting, str, int], str] = {}  # trained entries only
    for entry in entries:
        if entry.train_seed is None or (entry.setting, entry.allocator, entry.train_seed) in wanted:
            continue
        scenario = scenarios[entry.setting]
        key = train_key(
            scenario, entry.allocator, entry.train_seed, options.total_steps, sweep.software
        )
        wanted[(entry.setting, entry.allocator, entry.train_seed)] = key
        record = train_cache.get(key)
        if record is not None and not _checkpoint_ok(sweep.out / "cache", record):
            sweep.keep_warning(
                f"{train_cache.path(key)}: its checkpoint is missing or changed, retraining"
            )
            record = None
        if record is not None or key in todo:
            continue
        folder = sweep.out / "cache" / "train" / key
        shutil.rmtree(folder, ignore_errors=True)  # what an interrupted training left
        folder.mkdir(parents=True)
        todo[key] = _train_payload(entry, key, folder, options.total_steps)
    sweep.result.train_cached = len(set(wanted.values())) - len(todo)
    for payload, done in sweep.run(list(todo.values()), "training"):
        record = {name: payload[name] for name in ("key", "algo", "train_seed", "total_steps")}
        record["checkpoint"] = f"train/{payload['key']}/run/policy.pt"
        train_cache.put(payload["key"], record | {"sha256": done["sha256"]})
        sweep.result.trained += 1
    checkpoints: Trained = {}
    for ident, key in wanted.items():
        trained = train_cache.get(key)
        assert trained is not None
        rel = f"cache/{trained['checkpoint']}"
        checkpoints[ident] = (str((sweep.out / rel).resolve()), rel, trained["sha256"])
    return checkpoints


def _evaluate_all(sweep: _Sweep, payloads: Mapping[str, Payload]) -> dict[str, dict[str, Any]]:
    """The record of every evaluation job: from the cache, else run (the costly first)."""
    cache = sweep.cache(required=("metrics",))
    records: dict[str, dict[str, Any]] = {}
    for key in payloads:
        record = cache.get(key)
        if record is not None:
            records[key] = record
    todo = sorted(
        (p for k, p in payloads.items() if k not in records), key=lambda p: (-p["_cost"], p["key"])
    )
    sweep.result.unique, sweep.result.cached = len(payloads), len(records)
    for payload, record in sweep.run(todo, "evaluation"):
        cache.put(payload["key"], record)
        records[payload["key"]] = json.loads(json.dumps(record, sort_keys=True))
        sweep.result.computed += 1
    return records


def _checkpoint_of(
    entry: Entry, checkpoints: Trained, shipped: Mapping[tuple[Setting, str], tuple[str, str]]
) -> str:
    """The checkpoint column of ``entry``'s row: trained, shipped, or none."""
    if entry.train_seed is not None:
        return checkpoints[(entry.setting, entry.allocator, entry.train_seed)][1]
    if entry.allocator in LEARNED:
        return shipped[(entry.setting, entry.allocator)][0]
    return ""


def _row(
    entry: Entry, key: str, scenario: Scenario, record: Mapping[str, Any], software: str
) -> dict[str, Any]:
    """One results.csv row (``_order``: its place among the experiment's, removed after)."""
    return {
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
        "checkpoint": "",
        "seed": entry.seed,
        **record["metrics"],
        "gastwin_version": software,
        "key": key,
        "_order": entry.order,
    }


def _checkpoint_ok(cache_root: Path, record: dict[str, Any]) -> bool:
    path = cache_root / str(record["checkpoint"])
    return path.is_file() and file_sha256(path) == record["sha256"]
