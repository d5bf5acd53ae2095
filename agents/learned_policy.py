"""The policy of a learned allocator: a checkpoint's network answers decisions.

A checkpoint trained work-conserving (all the shipped ones) acts greedily on its network's
outputs, the actor's argmax or the highest Q-value; an older PPO checkpoint without that rule
is sampled (seeded by ``reset``). See :mod:`agents.learned` for the registered names and the
shipped checkpoints.
"""

from __future__ import annotations

import json
from pathlib import Path as FsPath

import numpy as np
import torch
from torch import nn

from agents.checkpoints import CheckpointError, load_checkpoint
from agents.env import effective_mask, observation_size, observe
from agents.networks import ObsLayout, SlotScorer, mlp
from desim.decision import Decision
from desim.rng import stream
from desim.scenario import Scenario

__all__ = ["LearnedPolicy"]


def _scorer_from(data: dict, key: str, path: FsPath) -> nn.Module:
    """Rebuild the scoring network of a checkpoint (slot scorer, or a plain MLP)."""
    try:
        if data.get("net") == "slot":
            net: nn.Module = SlotScorer(ObsLayout(*data["layout"]), int(data["hidden"]))
        else:
            net = mlp(int(data["obs_dim"]), int(data["n_actions"]), int(data["hidden"]))
        net.load_state_dict(data[key])
    except (KeyError, RuntimeError, TypeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: network weights do not fit ({str(err).splitlines()[0][:120]})"
        ) from None
    return net


class LearnedPolicy:
    """Acts greedily on a checkpoint's masked outputs, or samples its masked actor (seeded) for
    a PPO checkpoint trained without the work-conserving rule; ``deterministic`` overrides."""

    def __init__(
        self, checkpoint: str | FsPath, scenario: Scenario, deterministic: bool | None = None
    ):
        self.path = FsPath(checkpoint)
        n_actions = scenario.tasks.candidates + 2
        data = load_checkpoint(self.path, obs_dim=observation_size(scenario), n_actions=n_actions)
        key = "actor" if "actor" in data else "q"
        if key not in data:
            raise CheckpointError(f"{self.path}: has neither 'actor' nor 'q' weights")
        self.algo = data["algo"]
        try:  # the action rule it was trained under (absent in older checkpoints: off)
            trained = json.loads(data.get("args") or "{}")
        except (TypeError, ValueError):
            raise CheckpointError(f"{self.path}: its training arguments are not JSON") from None
        self.work_conserving = bool(trained.get("work_conserving", False))
        self.charge_below_frac = trained.get("charge_below_frac")  # absent in older ones
        # a PPO actor trained without the work-conserving rule is sampled: its argmax prefers
        # "wait", the one action that gets all of its probability mass, even where serving
        # some task is far more likely. With "wait" masked beside valid work that reason is
        # gone and the argmax is the better policy (shipped dtppo on gas_station, seeds
        # 100-109: wait 1.05 min against 1.22 sampled), as is usual for evaluating PPO.
        if deterministic is None:
            deterministic = key == "q" or self.work_conserving
        self.deterministic = deterministic
        self._rng = np.random.default_rng(0)
        self.net = _scorer_from(data, key, self.path)
        self.net.eval()

    def reset(self, seed: int) -> None:
        self._rng = stream(seed, "policy", 1)

    def act(self, decision: Decision) -> int:
        with torch.no_grad():
            out = self.net(torch.as_tensor(observe(decision)).unsqueeze(0)).numpy()[0].astype(float)
        mask = effective_mask(decision, self.work_conserving, self.charge_below_frac)
        out = np.where(mask, out, -np.inf)
        if self.deterministic:
            return int(np.argmax(out))
        probs = np.exp(out - out.max())  # the actor's masked softmax
        return int(self._rng.choice(len(probs), p=probs / probs.sum()))
