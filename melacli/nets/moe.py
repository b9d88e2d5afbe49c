"""The mixture-of-experts baseline (note S3, eq. 4 there): blend the experts' *outputs*.

``o = sum_n alpha_n o_n`` where ``o_n`` is expert n's full last-layer output (B, 2 * act_dim):
its pre-tanh mean and its raw (pre-squash) log-std. The blended mean then goes through tanh and
the blended raw log-std through the same squash as a single expert. Blending the pre-tanh outputs
keeps MoE and MELA identical up to where they differ (parameters vs outputs) and makes a one-hot
gate reproduce the selected expert exactly in both.
"""

from __future__ import annotations

import torch

from melacli.nets.actor import ActorOutput
from melacli.nets.mela import GatedExpertsActor


class MoeActor(GatedExpertsActor):
    """MoE: output blending.

    Shapes: ``forward(obs (B, obs_dim)) -> ActorOutput(mean (B, A), log_std (B, A), alpha (B, N))``.
    """

    arch = "moe"

    def forward(self, obs: torch.Tensor) -> ActorOutput:
        return self.blend(obs, self.gate_weights(obs))

    def blend(self, obs: torch.Tensor, alpha: torch.Tensor) -> ActorOutput:
        """The experts' outputs mixed by weights ``alpha`` (B, N) (the gate's, or given) on
        ``obs`` (B, obs_dim)."""
        outs = self.experts.all_outputs(self.expert_in(obs))  # (N, B, 2A)
        out = torch.einsum("bn,nbo->bo", alpha.to(outs.dtype), outs)
        mean, log_std = self.split_output(out)
        return ActorOutput(mean, log_std, alpha)
