"""Training callbacks (Stable-Baselines3's pattern): what a training loop reports, as a list.

Every trainer (:mod:`agents.ppo`, :mod:`agents.dqn`, :mod:`agents.imitation`,
:mod:`agents.generalist`) runs its loop and tells a :class:`CallbackList` three things:
``on_iteration`` after each iteration (a PPO iteration, a DQN log interval, a DAgger round)
with its log row, ``on_checkpoint`` when a checkpoint is due, and ``on_end`` once, after the
last. What the trainers used to write by hand each is a callback here: the CSV log
(:class:`CsvLog`), TensorBoard (:class:`TensorBoard`), the progress bar (:class:`ProgressBar`)
or lines (:class:`ProgressLines`), and checkpoints (:class:`SaveCheckpoint`). A caller adds its
own through ``train(args, callbacks=[...])``.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from agents.checkpoints import save_checkpoint

__all__ = [
    "EPISODE_METRICS",
    "Callback",
    "CallbackList",
    "CsvLog",
    "Iteration",
    "ProgressBar",
    "ProgressLines",
    "SaveCheckpoint",
    "TensorBoard",
    "append_log",
    "episode_means",
]

#: the headline metrics of finished training episodes that the log rows carry
EPISODE_METRICS = (
    "completion_pct",
    "mean_wait_min",
    "energy_wh",
    "cost",
    "mean_backlog",
    "mean_deficit_wh",
)


def episode_means(episodes: list[dict[str, Any]], last: int = 8) -> dict[str, float]:
    """Means of the headline metrics over the last ``last`` finished training episodes."""
    recent = episodes[-last:]
    if not recent:
        return {}
    return {key: float(np.mean([m[key] for m in recent])) for key in EPISODE_METRICS}


@dataclass(frozen=True)
class Iteration:
    """Where a training run is: its iteration (or round, or DQN step) ``index``, the
    environment steps so far (``step``), the iteration's log row and whether it is the last."""

    index: int
    step: int
    row: Mapping[str, Any] = field(default_factory=dict)
    last: bool = False


class Callback:
    """One thing a training run reports to; every hook does nothing unless overridden."""

    def on_iteration(self, it: Iteration) -> None:
        """After each iteration, with its log row."""

    def on_checkpoint(self, it: Iteration) -> None:
        """When the trainer's checkpoint schedule says a checkpoint is due."""

    def on_end(self, it: Iteration) -> None:
        """Once, after the last iteration (``it``: where the run ended)."""


class CallbackList(Callback):
    """Callbacks called in order."""

    def __init__(self, callbacks: Iterable[Callback]):
        self.callbacks = list(callbacks)

    def on_iteration(self, it: Iteration) -> None:
        """Every callback's ``on_iteration``."""
        for cb in self.callbacks:
            cb.on_iteration(it)

    def on_checkpoint(self, it: Iteration) -> None:
        """Every callback's ``on_checkpoint``."""
        for cb in self.callbacks:
            cb.on_checkpoint(it)

    def on_end(self, it: Iteration) -> None:
        """Every callback's ``on_end``."""
        for cb in self.callbacks:
            cb.on_end(it)


def append_log(path: Path, row: Mapping[str, Any], columns: Sequence[str] | None = None) -> None:
    """Append ``row`` to the CSV log at ``path``, its header first if the file is new:
    ``columns`` (missing values empty, others left out), or the row's own keys."""
    new = not path.exists() or path.stat().st_size == 0
    with path.open("a", newline="") as fh:
        if columns is None:
            w = csv.DictWriter(fh, fieldnames=list(row))
            out = dict(row)
        else:
            w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
            out = {k: row.get(k, "") for k in columns}
        if new:
            w.writeheader()
        w.writerow(out)


class CsvLog(Callback):
    """``log.csv``: a row per iteration (:func:`append_log`)."""

    def __init__(self, path: Path, columns: Sequence[str] | None = None):
        self.path, self.columns = path, columns

    def on_iteration(self, it: Iteration) -> None:
        """Append the iteration's row."""
        append_log(self.path, it.row, self.columns)


class TensorBoard(Callback):
    """Every value of every row as a scalar at the run's step, under ``folder`` (nothing if
    tensorboard is not installed: the CSV log always exists)."""

    def __init__(self, folder: Path):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            self.writer = None
        else:
            self.writer = SummaryWriter(str(folder))

    def on_iteration(self, it: Iteration) -> None:
        """One scalar per column of the row."""
        if self.writer is not None:
            for key, value in it.row.items():
                self.writer.add_scalar(key, value, it.step)

    def on_end(self, it: Iteration) -> None:
        """Close the writer."""
        if self.writer is not None:
            self.writer.close()


class ProgressBar(Callback):
    """A tqdm bar of ``total`` units counted by the iteration's ``index`` or ``step`` (from
    ``start``), with ``postfix`` of each row shown beside it."""

    def __init__(
        self,
        total: int,
        *,
        desc: str = "iterations",
        unit: str = "it",
        count: Literal["index", "step"] = "index",
        start: int = 0,
        postfix: Callable[[Mapping[str, Any]], dict[str, str]] | None = None,
    ):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit=unit)
        self.count, self.start, self.postfix = count, start, postfix

    def _advance(self, it: Iteration) -> None:
        self.bar.update(getattr(it, self.count) - self.start - self.bar.n)

    def on_iteration(self, it: Iteration) -> None:
        """Move the bar to the iteration."""
        self._advance(it)
        if self.postfix is not None:
            self.bar.set_postfix(**self.postfix(it.row))

    def on_end(self, it: Iteration) -> None:
        """Move the bar to the end and close it."""
        self._advance(it)
        self.bar.close()


class ProgressLines(Callback):
    """A printed line per iteration, ``line(row)``."""

    def __init__(self, line: Callable[[Mapping[str, Any]], str]):
        self.line = line

    def on_iteration(self, it: Iteration) -> None:
        """Print the iteration's line."""
        print(self.line(it.row), flush=True)


class SaveCheckpoint(Callback):
    """``make(it)`` saved to ``path`` (:func:`agents.checkpoints.save_checkpoint`) whenever a
    checkpoint is due, or, with ``at_end``, once at the end."""

    def __init__(
        self, path: Path, make: Callable[[Iteration], dict[str, Any]], at_end: bool = False
    ):
        self.path, self.make, self.at_end = path, make, at_end

    def on_checkpoint(self, it: Iteration) -> None:
        """Save the checkpoint (unless this one is the end's)."""
        if not self.at_end:
            save_checkpoint(self.path, self.make(it))

    def on_end(self, it: Iteration) -> None:
        """Save the end's checkpoint."""
        if self.at_end:
            save_checkpoint(self.path, self.make(it))
