"""The policy of a learned allocator: a checkpoint's network answers decisions.

A checkpoint trained work-conserving (all the shipped ones) acts greedily on its network's
outputs, the actor's argmax or the highest Q-value; an older PPO checkpoint without that rule
is sampled (seeded by ``reset``). See :mod:`agents.shipped` for the registered names and the
shipped checkpoints.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path as FsPath

import numpy as np
import torch
from torch import nn

from agents.checkpoints import CheckpointError, load_checkpoint
from agents.env import effective_mask, observation_size, observe
from agents.networks import ObsLayout, SlotScorer, mlp
from agents.set_net import SetScorer
from agents.set_obs import SetLayout, SetObserver
from desim.decision import Decision
from desim.rng import stream
from desim.scenario import Scenario

__all__ = ["LearnedPolicy"]


def _scorer_from(data: dict, key: str, path: FsPath, layout: SetLayout | None = None) -> nn.Module:
    """Rebuild the scoring network of a checkpoint (set net, slot scorer, or a plain MLP);
    ``layout``: the rows of a general set net's observation (its weights fit any)."""
    try:
        if data.get("net") == "set":
            net: nn.Module = SetScorer(
                layout or SetLayout(*data["layout"]), int(data["d_model"]), int(data["layers"])
            )
        elif data.get("net") == "slot":
            net = SlotScorer(ObsLayout(*data["layout"]), int(data["hidden"]))
        else:
            net = mlp(int(data["obs_dim"]), int(data["n_actions"]), int(data["hidden"]))
        net.load_state_dict(data[key])
    except (KeyError, RuntimeError, TypeError, ValueError) as err:
        raise CheckpointError(
            f"{path}: network weights do not fit ({str(err).splitlines()[0][:120]})"
        ) from None
    return net


def _traced(net: SetScorer):
    """``net`` traced and frozen for one observation at a time (same outputs; a test checks
    it on real observations)."""
    import warnings

    example = torch.zeros(1, net.layout.size)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.jit.freeze(torch.jit.trace(net, example))


def checkpoint_info(path: FsPath, data: dict) -> dict:
    """What a checkpoint is, for the run's note and ``--json``: its file, algorithm, the
    scenario it was made for, whether it is the generalist, and what it was trained on."""
    info = {
        "file": path.name,
        "algo": str(data.get("algo")),
        "trained_for": str(data.get("scenario") or "unknown"),
        "general": bool(data.get("general")),
    }
    raw = data.get("trained_on")
    if isinstance(raw, str):
        with contextlib.suppress(ValueError):
            info["trained_on"] = json.loads(raw)
    return info


class LearnedPolicy:
    """Acts greedily on a checkpoint's masked outputs, or samples its masked actor (seeded) for
    a PPO checkpoint trained without the work-conserving rule; ``deterministic`` overrides."""

    def __init__(
        self, checkpoint: str | FsPath, scenario: Scenario, deterministic: bool | None = None
    ):
        self.path = FsPath(checkpoint)
        n_actions = scenario.tasks.candidates + 2
        slot_size = observation_size(scenario)
        data = load_checkpoint(
            self.path,
            obs_dim=lambda d: None if d.get("net") == "set" else slot_size,
            n_actions=lambda d: None if d.get("general") else n_actions,
        )
        self.general = bool(data.get("general"))
        self.checkpoint_info = checkpoint_info(self.path, data)
        self._layout: SetLayout | None = None
        self._observe = self._observer(data, scenario)  # a set net: checks its layout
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
        self.net = _scorer_from(data, key, self.path, self._layout)
        self.net.eval()
        self._forward = self.net
        if isinstance(self.net, SetScorer):  # batch-1 inference: a frozen trace halves the
            self._forward = _traced(self.net)  # Python overhead of the encoder's small ops

    def _observer(self, data: dict, scenario: Scenario):
        """The observation function the network was trained on, checked against the scenario."""
        made_for = f"made for scenario '{self.checkpoint_info['trained_for']}'"
        if data.get("net") == "set":
            try:
                layout = SetLayout(*data["layout"])
            except (KeyError, TypeError) as err:
                raise CheckpointError(f"{self.path}: bad set layout ({err})") from None
            if self.general:  # any fleet, any candidate slots: the scenario's own rows
                here = SetLayout(scenario.robots.count, scenario.tasks.candidates)
                if (here.robot, here.task, here.glob) != (layout.robot, layout.task, layout.glob):
                    raise CheckpointError(
                        f"{self.path}: its rows have {layout.robot} robot, {layout.task} task "
                        f"and {layout.glob} global features, this version observes "
                        f"{here.robot}, {here.task} and {here.glob}"
                    )
                layout = here
            elif layout.slots != scenario.tasks.candidates:
                raise CheckpointError(
                    f"{self.path}: {made_for} with {layout.slots} candidate tasks, "
                    f"'{scenario.name}' has {scenario.tasks.candidates}"
                )
            elif scenario.robots.count > layout.max_robots:
                raise CheckpointError(
                    f"{self.path}: {made_for} with at most {layout.max_robots} robots, "
                    f"'{scenario.name}' has {scenario.robots.count}"
                )
            self._layout = layout
            observer = SetObserver(layout, time_free=bool(data.get("time_free")))
            return lambda d, mask: observer(d, mask)
        return lambda d, _mask: observe(d)

    def reset(self, seed: int) -> None:
        """Forget the previous run (the Policy protocol)."""
        self._rng = stream(seed, "policy", 1)

    def action_scores(self, decision: Decision) -> np.ndarray:
        """The network's outputs for every action, masked ones at -inf (the ranking that
        :mod:`agents.lookahead` uses)."""
        mask = effective_mask(decision, self.work_conserving, self.charge_below_frac)
        obs = self._observe(decision, mask)
        with torch.no_grad():
            out = self._forward(torch.as_tensor(obs).unsqueeze(0)).numpy()[0].astype(float)
        return np.where(mask, out, -np.inf)

    def act(self, decision: Decision) -> int:
        """The action for ``decision`` (the Policy protocol)."""
        out = self.action_scores(decision)
        if self.deterministic:
            return int(np.argmax(out))
        probs = np.exp(out - out.max())  # the actor's masked softmax
        return int(self._rng.choice(len(probs), p=probs / probs.sum()))
