"""Checkpoints of learned allocators: save, load (``weights_only=True``) and validate.

A checkpoint is a plain dictionary of tensors and primitive values (``torch.load`` with
``weights_only=True`` accepts nothing else): ``format``, ``algo``, ``obs_dim``, ``n_actions``,
``hidden``, ``actor`` and ``critic`` state dicts (a Q-network for DQN), the training ``args``,
``global_step``, and optionally the optimizer state for resuming. A file that is not such a
dictionary, or whose shapes do not fit the scenario, raises :class:`CheckpointError` with one
line naming the file and what is wrong, never an error from deep inside torch.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path as FsPath
from typing import Any

from desim.errors import PolicyError

__all__ = ["FORMAT", "CheckpointError", "load_checkpoint", "save_checkpoint"]

FORMAT = "gastwin-checkpoint-1"
_REQUIRED = ("format", "algo", "obs_dim", "n_actions", "hidden")


class CheckpointError(PolicyError):
    """A checkpoint file that cannot be used (unreadable, corrupt, or for another shape).

    A PolicyError, so the plant's command line reports it in one line with exit status 2."""


def save_checkpoint(path: str | FsPath, data: dict[str, Any]) -> None:
    """Write ``data`` (with ``format`` set) atomically: a crash never leaves half a file."""
    path = FsPath(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    import torch  # here, not at module level: CheckpointError must import without torch

    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({**data, "format": FORMAT}, tmp)
    tmp.replace(path)


def load_checkpoint(
    path: str | FsPath, *, obs_dim: int | None = None, n_actions: int | None = None
) -> dict[str, Any]:
    """Load and validate a checkpoint; ``obs_dim`` / ``n_actions``: what the scenario needs."""
    path = FsPath(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint file not found")
    import torch

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except (
        RuntimeError,
        pickle.UnpicklingError,
        EOFError,
        zipfile.BadZipFile,
        OSError,
        ValueError,
    ) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({first[:160]})") from None
    if not isinstance(data, dict):
        raise CheckpointError(f"{path}: not a checkpoint dictionary")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise CheckpointError(f"{path}: missing field '{missing[0]}'")
    if data["format"] != FORMAT:
        raise CheckpointError(f"{path}: format '{data['format']}', expected '{FORMAT}'")
    if obs_dim is not None and data["obs_dim"] != obs_dim:
        raise CheckpointError(
            f"{path}: made for observations of size {data['obs_dim']}, the scenario has {obs_dim}"
        )
    if n_actions is not None and data["n_actions"] != n_actions:
        raise CheckpointError(
            f"{path}: made for {data['n_actions']} actions, the scenario has {n_actions}"
        )
    return data
