"""The MELA actor (paper Fig. 6B, eq. 4-5): gate-weighted blend of the experts' parameters.

The gate maps ``obs[:, gate_index]`` to weights ``alpha`` (B, N); the synthesised network has
``W_i = sum_n alpha_n W_i^n`` and ``B_i = sum_n alpha_n B_i^n`` per sample and runs on
``obs[:, expert_index]``. Its last layer gives the pre-tanh mean and the raw log-std.
"""

from __future__ import annotations

import torch

from melacli.env import layout
from melacli.nets.actor import Actor, ActorOutput, Index, ObsSelect
from melacli.nets.bank import ExpertBank
from melacli.nets.gate import GateNet
from melacli.nets.mlp import LOG_STD_MAX, LOG_STD_MIN, ExpertMLP, with_inputs


class GatedExpertsActor(Actor):
    """Shared parts of MELA and MoE: an :class:`ExpertBank` and a :class:`GateNet`."""

    def __init__(
        self,
        n_experts: int = 8,
        act_dim: int = layout.ACT_DIM,
        expert_hidden: tuple[int, ...] = (256, 256),
        gate_hidden: tuple[int, ...] = (128, 128),
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
        expert_index: Index = layout.EXPERT_SLICE,
        gate_index: Index = layout.GATE_INDEX,
    ) -> None:
        super().__init__(act_dim, expert_index, log_std_min, log_std_max)
        self.n_experts = n_experts
        self.gate_in = ObsSelect(gate_index)
        self.experts = ExpertBank(
            n_experts, self.expert_in.size, act_dim, expert_hidden, log_std_min, log_std_max
        )
        self.gate = GateNet(self.gate_in.size, n_experts, gate_hidden)

    def load_expert(
        self,
        n: int,
        expert: ExpertMLP,
        src_index: list[int] | None = None,
        fixed: dict[int, float] | None = None,
    ) -> None:
        """Copy a stage-1 expert network into slot ``n`` (co-training initialisation).

        ``src_index``: the observation entries ``expert`` reads, when they differ from this
        actor's expert inputs (new inputs start with zero weights; entries these inputs lack
        are held at their ``fixed`` values, see :func:`melacli.nets.mlp.with_inputs`)."""
        if src_index is not None and list(src_index) != self.expert_in.indices:
            expert = with_inputs(expert, list(src_index), self.expert_in.indices, fixed)
        self.experts.load_expert(n, expert)

    def gate_weights(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> gate weights alpha (B, N)."""
        return self.gate(self.gate_in(obs))


class MelaActor(GatedExpertsActor):
    """MELA: parameter blending (eq. 4-5).

    Shapes: ``forward(obs (B, obs_dim)) -> ActorOutput(mean (B, A), log_std (B, A), alpha (B, N))``.
    """

    arch = "mela"

    def forward(self, obs: torch.Tensor) -> ActorOutput:
        return self.blend(obs, self.gate_weights(obs))

    def blend(self, obs: torch.Tensor, alpha: torch.Tensor) -> ActorOutput:
        """The synthesised network of weights ``alpha`` (B, N) (the gate's, or given) on
        ``obs`` (B, obs_dim)."""
        out = self.experts.blended_forward(self.expert_in(obs), alpha)
        mean, log_std = self.split_output(out)
        return ActorOutput(mean, log_std, alpha)

    def literal_forward(self, obs: torch.Tensor) -> ActorOutput:
        """Same as :meth:`forward` but with per-sample blended weights built explicitly."""
        alpha = self.gate_weights(obs)
        out = self.experts.literal_forward(self.expert_in(obs), alpha)
        mean, log_std = self.split_output(out)
        return ActorOutput(mean, log_std, alpha)
