"""Twin Q critics (double Q-learning): two 2x256 ReLU MLPs on ``concat(obs, action)``.

The critics see the full observation (goal included); only the actor is a MELA network.

The two networks' parameters are stored stacked, layer by layer: ``weight{i}`` (2, out, in)
and ``bias{i}`` (2, out), index 0 = Q1, 1 = Q2. Under bf16 autocast the forward runs both
networks as one batched matmul per layer (``baddbmm``), which halves the number of ops of the
forward and the backward (~0.35 ms less per forward+backward at batch 512 on this CPU); on this
CPU it gives bit for bit the numbers, gradients included, of two separate networks (tests check
it). Without autocast (fp32), batched and separate matmuls round differently, so the fp32 path
runs each network on its own slice of the stacked parameters, exactly as two ``nn.Linear``
stacks would. Without gradients, under CPU bf16 autocast, each network goes through
:func:`melacli.nets.fused.fused_linears` (oneDNN linear with fused ReLU).

Checkpoints written before the stacking (``q1.layers.{i}.weight`` ...) load unchanged:
:meth:`TwinQ._load_from_state_dict` stacks the old keys.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from melacli.nets import fused


class TwinQ(nn.Module):
    """Two independent Q networks ``(obs_dim + act_dim) -> hidden -> 1``, parameters stacked.

    Shapes: ``forward(obs (B, obs_dim), action (B, act_dim)) -> (q1 (B,), q2 (B,))``.
    ``weight{i}``: (2, out_i, in_i), ``bias{i}``: (2, out_i); initialised like ``nn.Linear``
    (uniform in +-1/sqrt(in_i)), the two networks independently.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.sizes = (obs_dim + act_dim, *hidden, 1)
        self.n_layers = len(self.sizes) - 1
        self._names = [(f"weight{i}", f"bias{i}") for i in range(self.n_layers)]
        for i, (n_in, n_out) in enumerate(zip(self.sizes[:-1], self.sizes[1:])):
            self.register_parameter(f"weight{i}", nn.Parameter(torch.empty(2, n_out, n_in)))
            self.register_parameter(f"bias{i}", nn.Parameter(torch.empty(2, n_out)))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """``nn.Linear``'s default initialisation, Q1's layers first, then Q2's (the order in
        which two separate MLPs drew their numbers)."""
        with torch.no_grad():
            for k in range(2):
                for i in range(self.n_layers):
                    w, b = self.layer(i)
                    nn.init.kaiming_uniform_(w[k], a=math.sqrt(5))
                    bound = 1.0 / math.sqrt(w.shape[-1])
                    nn.init.uniform_(b[k], -bound, bound)

    def layer(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Stacked ``(weight (2, out, in), bias (2, out))`` of layer ``i``."""
        w, b = self._names[i]
        return self._parameters[w], self._parameters[b]  # type: ignore[return-value]

    def layers(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """``[layer(0), layer(1), ...]``."""
        params = self._parameters
        return [(params[w], params[b]) for w, b in self._names]  # type: ignore[misc]

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([obs, action.to(obs.dtype)], dim=-1)
        if fused.applies(x):
            return self._separate(x, fused_path=True)
        if torch.is_autocast_enabled(x.device.type) and x.dim() == 2:
            return self._batched(x)
        return self._separate(x, fused_path=False)

    def _batched(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both networks as one ``baddbmm`` per layer: x (B, in) -> (q1 (B,), q2 (B,))."""
        h = x.unsqueeze(0).expand(2, *x.shape)  # fp32 view; autocast casts it in baddbmm
        last = self.n_layers - 1
        for i, (w, b) in enumerate(self.layers()):
            h = torch.baddbmm(b.unsqueeze(1), h, w.transpose(1, 2))
            if i < last:
                h = torch.relu(h)
        return h[0, :, 0], h[1, :, 0]

    def _separate(self, x: torch.Tensor, fused_path: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Each network on its slice of the parameters: x (B..., in) -> (q1 (B...), q2 (B...))."""
        out = []
        stacked = self.layers()
        for k in range(2):
            layers = [(w[k], b[k]) for w, b in stacked]
            if fused_path:
                h = fused.fused_linears(x, layers)
            else:
                h = x
                for i, (w, b) in enumerate(layers):
                    h = F.linear(h, w, b)
                    if i < self.n_layers - 1:
                        h = torch.relu(h)
            out.append(h.squeeze(-1))
        return out[0], out[1]

    def _load_from_state_dict(
        self, state_dict: dict[str, Any], prefix: str, *args: Any, **kwargs: Any
    ) -> None:
        """Accept the pre-stacking layout (``q1.layers.{i}.weight`` / ``.bias``, ``q2...``)."""
        legacy = {
            f"{prefix}{kind}{i}": [f"{prefix}q{k}.layers.{i}.{kind}" for k in (1, 2)]
            for i in range(self.n_layers)
            for kind in ("weight", "bias")
        }
        names = [name for pair in legacy.values() for name in pair]
        if all(name in state_dict for name in names) and not any(n in state_dict for n in legacy):
            for new, pair in legacy.items():
                state_dict[new] = torch.stack([state_dict.pop(name) for name in pair])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)


def stack_legacy_critic_opt_state(state: dict[str, Any], n_layers: int) -> dict[str, Any]:
    """Convert a critic Adam ``state_dict`` of the pre-stacking layout (12 parameters for two
    3-layer networks: Q1's weight, bias per layer, then Q2's) to the stacked one
    (``weight0, bias0, weight1, ...``, each (2, ...)). A state that already fits is returned
    as it is."""
    groups = state["param_groups"]
    if len(groups) != 1 or len(groups[0]["params"]) != 4 * n_layers:
        return state
    old = [state["state"].get(i) for i in groups[0]["params"]]
    per_net = 2 * n_layers
    new_state: dict[int, dict[str, Any]] = {}
    if all(s is not None for s in old):
        for j in range(per_net):  # j = 2 * layer + (0 weight | 1 bias)
            q1, q2 = old[j], old[per_net + j]
            assert q1 is not None and q2 is not None
            new_state[j] = {
                "step": q1["step"].clone() if torch.is_tensor(q1["step"]) else q1["step"],
                **{
                    key: torch.stack([q1[key], q2[key]])
                    for key in ("exp_avg", "exp_avg_sq")
                    if key in q1
                },
            }
    group = dict(groups[0], params=list(range(per_net)))
    return {"state": new_state, "param_groups": [group]}
