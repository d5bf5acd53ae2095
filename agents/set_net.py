"""The set-based network of DTPPO: an attention encoder over the fleet and the tasks, a pointer.

Input: the flat set observation of :mod:`agents.set_obs` (a global row, one row per robot,
one per candidate task, each with a ``present`` flag). Each kind of row gets its own linear
embedding; the tokens (one global, the robots, the tasks) pass through a small Transformer
encoder in which absent rows are masked out as keys, so fleet size and queue length are free
up to the layout's maxima. Outputs:

- :class:`SetScorer` (the actor, also usable as a Q-network): one score per task slot from a
  pointer MLP over (task token, global token, decider token), and the two fixed actions
  (charge, wait) from (global token, decider token); masking is the caller's business;
- :class:`SetCritic`: a value from the global token and mean-pooled robot and task tokens, its
  own encoder (separate from the actor's, with its own optimiser in training).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from agents.set_obs import SetLayout

__all__ = ["SetCritic", "SetEncoder", "SetScorer"]


def _init(layer: nn.Linear, gain: float) -> nn.Linear:
    nn.init.orthogonal_(layer.weight, gain)
    nn.init.zeros_(layer.bias)
    return layer


class SetEncoder(nn.Module):
    """Embeddings plus a Transformer encoder: tokens (B, 1 + R + N, d) and the key mask."""

    def __init__(self, layout: SetLayout, d_model: int = 64, layers: int = 2, heads: int = 4):
        super().__init__()
        self.layout = layout
        self.glob = _init(nn.Linear(layout.glob, d_model), np.sqrt(2))
        self.robot = _init(nn.Linear(layout.robot, d_model), np.sqrt(2))
        self.task = _init(nn.Linear(layout.task, d_model), np.sqrt(2))
        self.kind = nn.Parameter(torch.zeros(3, d_model))  # which kind of token
        layer = nn.TransformerEncoderLayer(
            d_model, heads, 2 * d_model, dropout=0.0, batch_first=True, norm_first=True
        )
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoded tokens of a batch of set observations and which are present."""
        g, robots, tasks = self.layout.split(obs)
        tokens = torch.cat(
            [
                (self.glob(g) + self.kind[0]).unsqueeze(1),
                self.robot(robots) + self.kind[1],
                self.task(tasks) + self.kind[2],
            ],
            dim=1,
        )
        present = torch.cat(
            [
                torch.ones_like(g[:, :1], dtype=torch.bool),
                robots[..., 0] > 0.5,
                tasks[..., 0] > 0.5,
            ],
            dim=1,
        )
        return self.encoder(tokens, src_key_padding_mask=~present), present


class SetScorer(nn.Module):
    """Scores of the task slots (a pointer) and of charge and wait (see the module)."""

    def __init__(
        self,
        layout: SetLayout,
        d_model: int = 64,
        layers: int = 2,
        fixed_bias: tuple[float, float] = (0.0, 0.0),
    ):
        super().__init__()
        self.layout = layout
        self.d_model = d_model
        self.layers = layers
        self.encode = SetEncoder(layout, d_model, layers)
        self.pointer = nn.Sequential(
            _init(nn.Linear(3 * d_model, d_model), np.sqrt(2)),
            nn.Tanh(),
            _init(nn.Linear(d_model, 1), 0.01),
        )
        fixed_in = _init(nn.Linear(2 * d_model, d_model), np.sqrt(2))
        fixed_out = _init(nn.Linear(d_model, 2), 0.01)
        self.fixed = nn.Sequential(fixed_in, nn.Tanh(), fixed_out)
        with torch.no_grad():  # a prior: an untrained actor serves a task rather than idle
            fixed_out.bias.copy_(torch.tensor(fixed_bias))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Logits of every action for a batch of set observations."""
        lay = self.layout
        h, _present = self.encode(obs)
        glob = h[:, 0]
        robots = h[:, 1 : 1 + lay.max_robots]
        tasks = h[:, 1 + lay.max_robots :]
        is_self = obs[:, lay.glob : lay.glob + lay.max_robots * lay.robot].reshape(
            obs.shape[0], lay.max_robots, lay.robot
        )[..., 1]
        me = (robots * is_self.unsqueeze(-1)).sum(dim=1)
        ctx = torch.cat([glob, me], dim=-1)
        pair = torch.cat([tasks, ctx.unsqueeze(1).expand(-1, lay.slots, -1)], dim=-1)
        return torch.cat([self.pointer(pair).squeeze(-1), self.fixed(ctx)], dim=-1)


class SetCritic(nn.Module):
    """State value from the pooled tokens of its own encoder."""

    def __init__(self, layout: SetLayout, d_model: int = 64, layers: int = 2):
        super().__init__()
        self.layout = layout
        self.encode = SetEncoder(layout, d_model, layers)
        self.head = nn.Sequential(
            _init(nn.Linear(3 * d_model, d_model), np.sqrt(2)),
            nn.Tanh(),
            _init(nn.Linear(d_model, 1), 1.0),
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """The value of each set observation of the batch."""
        lay = self.layout
        h, present = self.encode(obs)
        w = present.float().unsqueeze(-1)
        r_slice = slice(1, 1 + lay.max_robots)
        t_slice = slice(1 + lay.max_robots, None)
        robots = (h[:, r_slice] * w[:, r_slice]).sum(1) / w[:, r_slice].sum(1).clamp(min=1.0)
        tasks = (h[:, t_slice] * w[:, t_slice]).sum(1) / w[:, t_slice].sum(1).clamp(min=1.0)
        return self.head(torch.cat([h[:, 0], robots, tasks], dim=-1))
