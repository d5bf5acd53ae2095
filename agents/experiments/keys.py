"""Content keys of the experiments' jobs: what decides a job's result, as one sha256.

A *job* is one seeded run of one allocator on one fully resolved scenario (an evaluation
job), or one training run of a learned allocator (a training job, with ``--retrain``). A job's
key is the sha256 of a canonical JSON (sorted keys, no spaces) of what decides its result: the
resolved scenario (``Scenario.model_dump``), the allocator's name and parameters, the sha256 of
its checkpoint file if it is learned, the seed, and the software version.

The paper's sweep (:mod:`agents.experiments.runner`) keys the software by the gastwin version
with a digest of the Python sources of ``planning``, ``desim`` and ``agents``
(:func:`code_digest`; the report and the command line left out), so that no result is reused
after the code that made it changed, and none survives any commit. ``generalisation``, whose
oracle runs cost hours, keys it by the package version alone (:func:`package_version`) and
checks the code record by record instead: each record lists the sha256 of every project
module source its run had loaded when it finished (:func:`loaded_sources`), and is used only
while all of them are unchanged (:class:`SourceCheck`; a file gone or renamed, or a record
without the list, is a miss). A commit that changes a module no run loaded (the fleet, the
web viewer, a tool) keeps the cache. The data a run reads are in its key: the scenario (its
dump), the station file (its sha256) and the checkpoint (its sha256); the distance-field
store changes no result (:mod:`planning.fieldstore`).

Two choices where the issue was silent: the scenario's ``base_dir`` (where its TOML lay, a
path of this machine) and the station file's name are left out and the sha256 of the station
file (layout or map) is put in instead, so that keys do not depend on where gastwin is
installed but do change with the station's content; and a training job's key holds the
algorithm, training seed and step budget in place of a checkpoint.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from desim.scenario import Scenario

__all__ = [
    "SourceCheck",
    "canonical_json",
    "code_digest",
    "eval_key",
    "file_sha256",
    "flatten_metrics",
    "loaded_sources",
    "package_version",
    "scenario_identity",
    "sha256_text",
    "software_version",
    "station_file",
    "train_key",
]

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


#: the packages whose loaded modules a cached run of ``generalisation`` records (by file)
_TRACKED_PACKAGES = ("planning", "desim", "agents", "tools")


def _root() -> Path:
    return Path(__file__).resolve().parents[2]


@functools.cache
def code_digest() -> str:
    """sha256 (first 12 hex digits) of the Python sources that decide a job's result, so
    that a cached result is never reused after the code that made it changed (a version
    number alone does not move with every commit)."""
    root = _root()
    digest = hashlib.sha256()
    for package in _RESULT_PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if rel in _NOT_RESULTS:
                continue
            digest.update(rel.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]


def package_version() -> str:
    """The installed gastwin version (importlib.metadata; '0+unknown' when not installed)."""
    try:
        return version("gastwin")
    except PackageNotFoundError:
        return "0+unknown"


def software_version() -> str:
    """The installed gastwin version with the :func:`code_digest` of its sources, e.g.
    ``0.1.0+code.3f2a9c01b7de``."""
    return f"{package_version()}+code.{code_digest()}"


def loaded_sources(root: Path | None = None) -> dict[str, str]:
    """The sha256 of the source file of every module of ``planning``, ``desim``, ``agents``
    and ``tools`` loaded in this process (``sys.modules``), by path relative to the project
    root (``root``, default this checkout), sorted; the report and command-line modules that
    decide no result (those :func:`code_digest` leaves out) are left out too. A job records
    it when it finishes: what it loaded is what its result can depend on (a worker that ran
    other jobs before lists theirs too, which only makes the check stricter). A file is hashed
    the first time this process sees it and that sha256 kept (the code a module runs does not
    change after its import): a file edited later in a run is then a miss, not a record
    listing the new text (:func:`agents.experiments.timed.run_timed` calls this before the
    run too, so the modules already loaded are hashed before it starts)."""
    base = _root() if root is None else Path(root).resolve()
    out: dict[str, str] = {}
    for module in list(sys.modules.values()):
        name = getattr(module, "__file__", None)
        if not name:
            continue
        try:
            rel = Path(name).resolve().relative_to(base).as_posix()
        except ValueError:  # not of this checkout (the standard library, site-packages)
            continue
        if rel.split("/", 1)[0] not in _TRACKED_PACKAGES or rel in _NOT_RESULTS:
            continue
        path = base / rel
        if path not in _FIRST_SHA:
            with contextlib.suppress(OSError):
                _FIRST_SHA[path] = file_sha256(path)
        if path in _FIRST_SHA:
            out[rel] = _FIRST_SHA[path]
    return dict(sorted(out.items()))


_FIRST_SHA: dict[Path, str] = {}  # a module file's sha256 when this process first saw it


class SourceCheck:
    """Whether a cached record's module sources (:func:`loaded_sources`, its ``modules``
    field) are all unchanged in this checkout: a record without the field (made before the
    field existed), with a file that is gone or renamed, or with one whose sha256 differs is
    not current. Each file is hashed once per instance (one report or one sweep)."""

    def __init__(self, root: Path | None = None):
        self.root = _root() if root is None else Path(root).resolve()
        self._sha: dict[str, str | None] = {}

    def _current(self, rel: str) -> str | None:
        if rel not in self._sha:
            path = self.root / rel
            try:
                self._sha[rel] = file_sha256(path) if path.is_file() else None
            except OSError:
                self._sha[rel] = None
        return self._sha[rel]

    def __call__(self, record: dict[str, Any]) -> bool:
        modules = record.get("modules")
        if not isinstance(modules, dict) or not modules:
            return False
        return all(
            isinstance(rel, str) and self._current(rel) == sha for rel, sha in modules.items()
        )

    def digest(self, records: Any) -> str:
        """sha256 (12 hex digits) of the union of ``records``' module lists (path and sha):
        which sources the runs of a report were made with."""
        union: dict[str, str] = {}
        for record in records:
            union.update(record.get("modules") or {})
        return sha256_text(canonical_json(dict(sorted(union.items()))))[:12]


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
