"""Content keys of the experiments' jobs: what decides a job's result, as one sha256.

A *job* is one seeded run of one allocator on one fully resolved scenario (an evaluation
job), or one training run of a learned allocator (a training job, with ``--retrain``). A job's
key is the sha256 of a canonical JSON (sorted keys, no spaces) of what decides its result: the
resolved scenario (``Scenario.model_dump``), the allocator's name and parameters, the sha256 of
its checkpoint file if it is learned, the seed, and the software version: the gastwin version
with a digest of the Python sources of ``planning``, ``desim`` and ``agents``
(:func:`code_digest`; the report and the command line left out), so that no result is reused
after the code that made it changed. Two choices where the issue was silent: the scenario's
``base_dir`` (where its TOML lay, a path of this machine) and the station file's name are left
out and the sha256 of the station file (layout or map) is put in instead, so that keys do not
depend on where gastwin is installed but do change with the station's content; and a training
job's key holds the algorithm, training seed and step budget in place of a checkpoint.
"""

from __future__ import annotations

import functools
import hashlib
import json
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from desim.scenario import Scenario

__all__ = [
    "canonical_json",
    "code_digest",
    "eval_key",
    "file_sha256",
    "flatten_metrics",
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
