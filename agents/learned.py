"""Learned allocators as plant policies: a checkpoint answers decisions.

The shipped checkpoints live in ``agents/checkpoints/`` as ``<algo>-<scenario>.pt`` with a
model card (``MODEL_CARD.md``) giving the exact command, seed and steps that made each. The
policy ``dtppo`` on scenario S loads ``dtppo-S.pt``, or ``dtppo-gas_station.pt`` when there is
no checkpoint for S (observation shapes must fit: a checkpoint for another shape is refused).

Registering these names imports neither torch nor gymnasium: the policy registry is loaded by
every ``python -m desim.scenario``, and torch alone took about a second to import. The policy
class (:class:`agents.learned_policy.LearnedPolicy`, also reachable here) loads on first use.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path as FsPath
from typing import Any

from agents.checkpoints import CheckpointError
from desim.policy import register_policy
from desim.scenario import Scenario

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


def _factory(algo: str):
    def make(scenario: Scenario):
        from agents.learned_policy import LearnedPolicy

        return LearnedPolicy(shipped_checkpoint(algo, scenario.name), scenario)

    return make


for _algo, _text in (
    (
        "dtppo",
        "Ly+DTPPO: twin-assisted PPO with the Lyapunov drift-plus-penalty reward (shipped checkpoint)",
    ),
    (
        "dtppo-noly",
        "DTPPO without Lyapunov shaping: twin-assisted PPO on the cost reward (ablation)",
    ),
    (
        "drl",
        "PPO on the physical plant only, cost reward: our ablation without the twin, not the "
        "paper's DRL baseline (that is --policy dqn)",
    ),
    (
        "dqn",
        "DQN: value-based deep RL baseline (the paper's DRL), masked greedy (shipped checkpoint)",
    ),
    ("ddqn", "DDQN: Double DQN baseline, masked greedy (shipped checkpoint)"),
):
    register_policy(_algo, _text)(_factory(_algo))
