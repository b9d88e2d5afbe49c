"""Twin Q critics (double Q-learning): two 2x256 ReLU MLPs on ``concat(obs, action)``.

The critics see the full observation (goal included); only the actor is a MELA network.
"""

from __future__ import annotations

import torch
from torch import nn

from melacli.nets.mlp import MLP


class TwinQ(nn.Module):
    """Two independent Q networks ``(obs_dim + act_dim) -> hidden -> 1``.

    Shapes: ``forward(obs (B, obs_dim), action (B, act_dim)) -> (q1 (B,), q2 (B,))``.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.q1 = MLP(obs_dim + act_dim, hidden, 1)
        self.q2 = MLP(obs_dim + act_dim, hidden, 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action.to(obs.dtype)], dim=-1)
        return self.q1(x).squeeze(-1), self.q2(x).squeeze(-1)
