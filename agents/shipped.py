"""The shipped checkpoints as allocators: which file a scenario's learned allocator loads, and their registry entries.

The shipped checkpoints live in ``agents/checkpoints/`` as ``<algo>-<scenario>.pt`` with a
model card (``MODEL_CARD.md``) giving the exact command, seed and steps that made each. The
policy ``dtppo`` on scenario S loads ``dtppo-S.pt``, or the generalist ``dtppo-general.pt``
(:mod:`agents.generalist`: any fleet size, station, load and horizon) when there is no
checkpoint for S; the other learned allocators fall back to ``<algo>-gas_station.pt``, whose
observation shapes must fit (a checkpoint for another shape is refused in one line naming the
scenario and fleet it was made for). A run says which file it uses: a note on stderr when it
is not the scenario's own (INFO, ``-v``, when it is), and ``checkpoint`` in ``--json``.

The registry (:mod:`agents.registry`) names them through :func:`describe` and
:func:`learned_factory` without importing torch or gymnasium; the policy class
(:class:`agents.learned_policy.LearnedPolicy`, also reachable here) loads on first use.
"""

from __future__ import annotations

import logging
from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from agents.checkpoints import CheckpointError
from desim.scenario import Scenario

__all__ = [
    "describe",
    "learned_factory",
    "load_shipped",
    "shipped_checkpoint",
    "shipped_checkpoints",
]  # and LearnedPolicy, loaded lazily (module __getattr__)


def __getattr__(name: str) -> Any:
    if name == "LearnedPolicy":
        from agents.learned_policy import LearnedPolicy

        return LearnedPolicy
    raise AttributeError(f"module 'agents.shipped' has no attribute '{name}'")


log = logging.getLogger(__name__)

GENERAL = "general"  # the generalist's file: <algo>-general.pt
#: what the generalist was trained on (for --list, which must not open a checkpoint)
GENERAL_NOTE = (
    "generalist (any fleet size): warm-started episodes on gas_station_heavy, "
    "pathfinding_heavy, gas_station, 3 MovingAI maps and 4 generated yards, M 2-12, "
    "light to 2.2x the heavy load, imitating the cluster rule with a dock-aware charge "
    "threshold (MODEL_CARD.md)"
)


#: shipped scenarios on which the generalist measured better than the scenario's own file on
#: held-out seeds 93001-93010 at T = 300 and 1440 (docs/results/learned_generalist.md): the
#: allocator runs the generalist there (the own file stays, for the tables made with it)
GENERAL_PREFERRED: dict[str, tuple[str, ...]] = {"dtppo": ("gas_station_heavy",)}


def _folder() -> FsPath:
    return FsPath(str(resources.files("agents") / "checkpoints"))


def shipped_checkpoint(algo: str, scenario: str) -> FsPath:
    """Path of the shipped checkpoint of ``algo`` for ``scenario``: its own, else the
    generalist (``<algo>-general.pt``) if there is one, else gas_station's; the generalist
    first where :data:`GENERAL_PREFERRED` says it measured better."""
    folder = _folder()
    order: tuple[str, ...] = (scenario, GENERAL, "gas_station")
    if scenario in GENERAL_PREFERRED.get(algo, ()):
        order = (GENERAL, scenario)
    for name in order:
        path = folder / f"{algo}-{name}.pt"
        if path.is_file():
            return path
    raise CheckpointError(f"{folder}/{algo}-{scenario}.pt: no shipped checkpoint for '{algo}'")


def shipped_checkpoints(algo: str) -> list[str]:
    """The scenarios that ``algo`` has a shipped checkpoint of (``general`` last), from the
    file names alone (no torch)."""
    prefix = f"{algo}-"
    names = []
    for path in sorted(_folder().glob(f"{prefix}*.pt")):
        name = path.stem[len(prefix) :]
        # dtppo-noly-X.pt is not dtppo's
        if not any(
            path.stem.startswith(f"{other}-") for other in _ALGOS if other.startswith(prefix)
        ):
            names.append(name)
    return sorted(names, key=lambda n: (n == GENERAL, n))


def describe(algo: str, text: str) -> str:
    """``text`` with the checkpoints ``algo`` ships, from the file names alone (no torch)."""
    names = shipped_checkpoints(algo)
    own = [n for n in names if n != GENERAL]
    tail = f"; checkpoints: {', '.join(own)}" if own else ""
    if GENERAL in names:
        preferred = GENERAL_PREFERRED.get(algo, ())
        also = f" (and {', '.join(preferred)}, where it measured better)" if preferred else ""
        tail += f"; any other scenario{also}: {algo}-{GENERAL}.pt, the {GENERAL_NOTE}"
    elif own:
        tail += f"; any other scenario: {algo}-gas_station.pt if its shapes fit"
    return text + tail


def load_shipped(algo: str, scenario: Scenario) -> tuple[Any, str]:
    """The learned policy of ``algo`` on ``scenario`` and why it is not the scenario's own
    checkpoint ("" when it is): the scenario's own file if it fits (the generalist first
    where :data:`GENERAL_PREFERRED` says so), else the generalist (``<algo>-general.pt``),
    else gas_station's if its shapes fit (CheckpointError if not)."""
    from agents.learned_policy import LearnedPolicy

    path = shipped_checkpoint(algo, scenario.name)
    general = _folder() / f"{algo}-{GENERAL}.pt"
    why = (
        ""
        if path.stem == f"{algo}-{scenario.name}"
        else f"'{scenario.name}' has no checkpoint of its own"
    )
    if path == general and scenario.name in GENERAL_PREFERRED.get(algo, ()):
        why = (
            f"the generalist measured better than {algo}-{scenario.name}.pt on held-out seeds "
            "(docs/results/learned_generalist.md)"
        )
    try:
        policy = LearnedPolicy(path, scenario)
    except CheckpointError as err:
        if path == general or not general.is_file():
            raise
        # the scenario's own network cannot take this fleet or layout: the generalist can
        why = f"{path.name} does not fit ({str(err).split(': ', 1)[-1]})"
        policy = LearnedPolicy(general, scenario)
    return policy, why


def learned_factory(algo: str):
    """The factory of ``algo``'s shipped checkpoints: torch loads when it is called."""

    def make(scenario: Scenario):
        policy, why = load_shipped(algo, scenario)
        if not why:
            log.info("%s: checkpoint %s (made for this scenario)", algo, policy.path.name)
        else:
            log.warning("%s: %s: using %s (%s)", algo, why, policy.path.name, _made_for(policy))
        return policy

    return make


def _made_for(policy: Any) -> str:
    info = policy.checkpoint_info
    if not info.get("general"):
        return f"made for {info['trained_for']}"
    on = info.get("trained_on") or {}
    lo, hi = on.get("robots", ["?", "?"])
    fams = len(on.get("families", []))
    return f"the generalist: {fams} station families, M {lo}-{hi}, teacher {on.get('teacher', '?')}"


_ALGOS = ("dtppo", "dtppo-noly", "drl", "dqn", "ddqn")
