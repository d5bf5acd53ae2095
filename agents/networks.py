"""Networks of the learned allocators, shared by PPO, DQN and the policy that loads them.

The actor (and the Q-network) scores each candidate slot with one shared MLP over that slot's
features and a context vector (robot and system features), and the two fixed actions (charge,
wait) from the context: a task's score does not depend on which slot it landed in, which is
what the candidate ordering needs and what a plain MLP over the concatenated vector must learn
slot by slot. The critic is a plain MLP over the whole observation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

__all__ = ["ObsLayout", "SlotScorer", "SlotScorerNumpy", "mlp"]


@dataclass(frozen=True)
class ObsLayout:
    """Where the parts of the observation are (see agents.env): robot, slots, system."""

    robot: int
    slots: int
    per_slot: int
    system: int

    @property
    def size(self) -> int:
        """Length of the flat observation."""
        return self.robot + self.slots * self.per_slot + self.system

    def as_list(self) -> list[int]:
        """The sizes as a list (how a checkpoint records them)."""
        return [self.robot, self.slots, self.per_slot, self.system]


def mlp(n_in: int, n_out: int, hidden: int, out_gain: float = 1.0) -> nn.Sequential:
    """Two tanh hidden layers, orthogonal initialisation (CleanRL's layer_init)."""
    layers = [
        nn.Linear(n_in, hidden),
        nn.Tanh(),
        nn.Linear(hidden, hidden),
        nn.Tanh(),
        nn.Linear(hidden, n_out),
    ]
    for layer in layers:
        if isinstance(layer, nn.Linear):
            gain = out_gain if layer is layers[-1] else np.sqrt(2)
            nn.init.orthogonal_(layer.weight, gain)
            nn.init.zeros_(layer.bias)
    return nn.Sequential(*layers)


class SlotScorer(nn.Module):
    """Scores: one per candidate slot (shared MLP), then charge and wait (from the context)."""

    def __init__(
        self,
        layout: ObsLayout,
        hidden: int = 64,
        out_gain: float = 0.01,
        fixed_bias: tuple[float, float] = (0.0, 0.0),
    ):
        super().__init__()
        self.layout = layout
        first = nn.Linear(layout.robot + layout.system, hidden)
        self.context = nn.Sequential(first, nn.Tanh())
        nn.init.orthogonal_(first.weight, np.sqrt(2))
        nn.init.zeros_(first.bias)
        self.slot = mlp(layout.per_slot + hidden, 1, hidden, out_gain)
        self.fixed = nn.Linear(hidden, 2)
        nn.init.orthogonal_(self.fixed.weight, out_gain)
        with torch.no_grad():  # a prior: an untrained actor serves a task rather than idle
            self.fixed.bias.copy_(torch.tensor(fixed_bias))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Logits of every action for a batch of flat observations."""
        lay = self.layout
        batch = obs.shape[0]
        robot = obs[:, : lay.robot]
        end = lay.robot + lay.slots * lay.per_slot
        slots = obs[:, lay.robot : end].reshape(batch, lay.slots, lay.per_slot)
        ctx = self.context(torch.cat([robot, obs[:, end:]], dim=-1))
        pair = torch.cat([slots, ctx.unsqueeze(1).expand(batch, lay.slots, ctx.shape[-1])], dim=-1)
        scores = self.slot(pair).squeeze(-1)
        return torch.cat([scores, self.fixed(ctx)], dim=-1)


class SlotScorerNumpy:
    """A :class:`SlotScorer`'s forward on one observation in numpy (float32), for rollouts:
    the same weights and the same function as the module (to float rounding), without torch's
    per-operation cost, which on a batch of one is most of the time. Built from the module's
    current weights; rebuild it after they change."""

    def __init__(self, scorer: SlotScorer):
        lay = self.layout = scorer.layout
        w = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in scorer.state_dict().items()}
        self.context_w, self.context_b = w["context.0.weight"], w["context.0.bias"]
        first = w["slot.0.weight"]  # (hidden, per_slot + hidden): the slot's part, the context's
        self.slot_w0, self.slot_ctx_w0 = first[:, : lay.per_slot].T.copy(), first[:, lay.per_slot :]
        self.slot_b0 = w["slot.0.bias"]
        self.slot_w1, self.slot_b1 = w["slot.2.weight"].T.copy(), w["slot.2.bias"]
        self.slot_w2, self.slot_b2 = w["slot.4.weight"][0], w["slot.4.bias"][0]
        self.fixed_w, self.fixed_b = w["fixed.weight"], w["fixed.bias"]
        self._end = lay.robot + lay.slots * lay.per_slot

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The logits (slots + 2) of one observation (1-D, float32)."""
        lay, end = self.layout, self._end
        ctx = np.tanh(
            self.context_w @ np.concatenate([obs[: lay.robot], obs[end:]]) + self.context_b
        )
        slots = obs[lay.robot : end].reshape(lay.slots, lay.per_slot)
        h = np.tanh(slots @ self.slot_w0 + (self.slot_ctx_w0 @ ctx + self.slot_b0))
        h = np.tanh(h @ self.slot_w1 + self.slot_b1)
        scores = h @ self.slot_w2 + self.slot_b2
        return np.concatenate([scores, self.fixed_w @ ctx + self.fixed_b])
