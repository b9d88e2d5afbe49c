"""The gating network (paper Fig. 6B): 2x128 ReLU, softmax over the experts."""

from __future__ import annotations

import torch
from torch import nn

from melacli.nets.mlp import MLP


class GateNet(nn.Module):
    """Gate: ``in_dim -> 2x128 ReLU -> n_experts`` followed by a softmax.

    Shapes: ``forward(x: (B, in_dim)) -> alpha (B, n_experts)``, rows sum to 1, entries in [0, 1].
    """

    def __init__(self, in_dim: int, n_experts: int = 8, hidden: tuple[int, ...] = (128, 128)):
        super().__init__()
        self.net = MLP(in_dim, hidden, n_experts)
        self.n_experts = n_experts

    def logits(self, x: torch.Tensor) -> torch.Tensor:
        """Pre-softmax scores (B, n_experts)."""
        return self.net(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.softmax(self.logits(x), dim=-1)
