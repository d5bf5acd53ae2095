"""The actor-critic of the learned allocators and its checkpoint: trained by DTPPO
(:mod:`agents.ppo`) and the imitation warm starts, loaded by :mod:`agents.learned_policy`.

:class:`ActorCritic` is a masked categorical actor with a critic, on the slot observation
(:mod:`agents.networks`) or the set observation (:mod:`agents.set_net`);
:func:`checkpoint_dict` is what every trainer of it saves (:mod:`agents.checkpoints` loads it).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, ClassVar, Protocol

import torch
from torch import nn

from agents.networks import ObsLayout, SlotScorer, mlp
from agents.set_net import SetCritic, SetScorer
from agents.set_obs import SetLayout

__all__ = ["ActorCritic", "TrainingArgs", "checkpoint_dict", "masked_logits"]


class ActorCritic(nn.Module):
    """A masked categorical actor and a critic: slot scorer and MLP (``layout`` an ObsLayout)
    or the set network's scorer and critic (``layout`` a SetLayout)."""

    def __init__(
        self,
        layout: ObsLayout | SetLayout,
        n_actions: int,
        hidden: int = 64,
        d_model: int = 64,
        layers: int = 2,
    ):
        super().__init__()
        if n_actions != layout.slots + 2:
            raise ValueError(f"{n_actions} actions for {layout.slots} candidate slots")
        self.layout, self.obs_dim, self.n_actions, self.hidden = (
            layout,
            layout.size,
            n_actions,
            hidden,
        )
        self.net_kind = "set" if isinstance(layout, SetLayout) else "slot"
        self.d_model, self.layers = d_model, layers
        if isinstance(layout, SetLayout):
            self.actor: nn.Module = SetScorer(layout, d_model, layers, fixed_bias=(-2.0, -2.0))
            self.critic: nn.Module = SetCritic(layout, d_model, layers)
        else:
            self.actor = SlotScorer(layout, hidden, out_gain=0.01, fixed_bias=(-2.0, -2.0))
            self.critic = mlp(layout.size, 1, hidden, 1.0)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """The critic's value of each observation of the batch."""
        return self.critic(obs).squeeze(-1)

    def dist(self, obs: torch.Tensor, mask: torch.Tensor) -> torch.distributions.Categorical:
        """The actor's masked action distribution for each observation of the batch."""
        # validate_args off: the argument checks cost more than the network on small batches
        return torch.distributions.Categorical(
            logits=masked_logits(self.actor(obs), mask), validate_args=False
        )


def masked_logits(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Logits with masked actions at a large negative value: never sampled, no NaN."""
    return torch.where(mask, logits, torch.full_like(logits, -1e8))


class TrainingArgs(Protocol):
    """What a checkpoint records of any trainer's arguments (a dataclass with ``algo`` and
    ``scenario``: PPO's, DQN's, the imitation's and the generalist's ``Args``)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]

    algo: str
    scenario: str


def checkpoint_dict(
    model: ActorCritic,
    args: TrainingArgs,
    global_step: int,
    iteration: int,
    optimizers: tuple[torch.optim.Optimizer, torch.optim.Optimizer] | None = None,
) -> dict[str, Any]:
    """The checkpoint of ``model``, with ``args`` as the run's record."""
    data: dict[str, Any] = {
        "algo": args.algo,
        "obs_dim": model.obs_dim,
        "n_actions": model.n_actions,
        "hidden": model.hidden,
        "layout": model.layout.as_list(),
        "net": model.net_kind,
        "actor": model.actor.state_dict(),
        "critic": model.critic.state_dict(),
        "args": json.dumps(dataclasses.asdict(args)),
        "global_step": global_step,
        "iteration": iteration,
        "scenario": args.scenario,
    }
    if model.net_kind == "set":
        data["d_model"], data["layers"] = model.d_model, model.layers
    if optimizers is not None:
        data["optimizer"] = optimizers[0].state_dict()
        data["critic_optimizer"] = optimizers[1].state_dict()
    return data
