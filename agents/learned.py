"""Learned allocators as plant policies: a checkpoint answers decisions.

The shipped checkpoints live in ``agents/checkpoints/`` as ``<algo>-<scenario>.pt`` with a
model card (``MODEL_CARD.md``) giving the exact command, seed and steps that made each. The
policy ``dtppo`` on scenario S loads ``dtppo-S.pt``, or ``dtppo-gas_station.pt`` when there is
no checkpoint for S (observation shapes must fit: a checkpoint for another shape is refused).

The registry (:mod:`agents.registry`) names them without importing this module, torch or
gymnasium; the policy class (:class:`agents.learned_policy.LearnedPolicy`, also reachable
here) loads on first use.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from agents.checkpoints import CheckpointError

__all__ = ["shipped_checkpoint"]  # and LearnedPolicy, loaded lazily (module __getattr__)


def __getattr__(name: str) -> Any:
    if name == "LearnedPolicy":
        from agents.learned_policy import LearnedPolicy

        return LearnedPolicy
    raise AttributeError(f"module 'agents.learned' has no attribute '{name}'")


def shipped_checkpoint(algo: str, scenario: str) -> FsPath:
    """Path of the shipped checkpoint of ``algo`` for ``scenario`` (gas_station as fallback)."""
    folder = FsPath(str(resources.files("agents") / "checkpoints"))
    for name in (scenario, "gas_station"):
        path = folder / f"{algo}-{name}.pt"
        if path.is_file():
            return path
    raise CheckpointError(f"{folder}/{algo}-{scenario}.pt: no shipped checkpoint for '{algo}'")
