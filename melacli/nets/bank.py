"""A bank of N same-shaped expert networks stored as stacked tensors.

Layer ``i`` of expert ``n`` is ``weights[i][n]`` (in_i, out_i) and ``biases[i][n]`` (out_i,),
i.e. ``x @ W + B`` (the transpose of ``nn.Linear.weight``). MELA blends the parameters of the
bank (eq. 4-5); MoE blends the outputs of its experts (note S3).
"""

from __future__ import annotations

import torch
from torch import nn

from melacli.nets.mlp import LOG_STD_MAX, LOG_STD_MIN, ExpertMLP


class ExpertBank(nn.Module):
    """N experts with the :class:`ExpertMLP` structure ``in_dim -> hidden -> 2 * act_dim``."""

    def __init__(
        self,
        n_experts: int,
        in_dim: int,
        act_dim: int,
        hidden: tuple[int, ...] = (256, 256),
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
    ) -> None:
        super().__init__()
        self.n_experts = n_experts
        self.in_dim = in_dim
        self.act_dim = act_dim
        self.hidden = tuple(hidden)
        sizes = (in_dim, *hidden, 2 * act_dim)
        self.weights = nn.ParameterList(
            nn.Parameter(torch.empty(n_experts, a, b)) for a, b in zip(sizes[:-1], sizes[1:])
        )
        self.biases = nn.ParameterList(nn.Parameter(torch.empty(n_experts, b)) for b in sizes[1:])
        for n in range(n_experts):
            self.load_expert(n, ExpertMLP(in_dim, act_dim, hidden, log_std_min, log_std_max))

    @property
    def n_layers(self) -> int:
        return len(self.weights)

    @torch.no_grad()
    def load_expert(self, n: int, expert: ExpertMLP) -> None:
        """Copy the parameters of a (stage-1) expert network into slot ``n``, exactly."""
        if not 0 <= n < self.n_experts:
            raise IndexError(f"expert slot {n} out of range 0..{self.n_experts - 1}")
        if len(expert.layers) != self.n_layers:
            raise ValueError(f"expert has {len(expert.layers)} layers, bank {self.n_layers}")
        for i, layer in enumerate(expert.layers):
            assert isinstance(layer, nn.Linear)
            if tuple(layer.weight.T.shape) != tuple(self.weights[i].shape[1:]):
                raise ValueError(
                    f"layer {i}: expert weight {tuple(layer.weight.T.shape)} does not fit "
                    f"bank slot {tuple(self.weights[i].shape[1:])}"
                )
            self.weights[i][n].copy_(layer.weight.T)
            self.biases[i][n].copy_(layer.bias)

    @torch.no_grad()
    def expert(self, n: int) -> ExpertMLP:
        """A stand-alone copy of expert ``n`` as an :class:`ExpertMLP` (for analysis/export)."""
        mlp = ExpertMLP(self.in_dim, self.act_dim, self.hidden)
        mlp.to(self.weights[0].device)
        for i, layer in enumerate(mlp.layers):
            assert isinstance(layer, nn.Linear)
            layer.weight.copy_(self.weights[i][n].T)
            layer.bias.copy_(self.biases[i][n])
        return mlp

    def blended_forward(self, x: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """The synthesised network (eq. 4-5) without building per-sample weights.

        The blend is linear in the parameters, so each layer is computed exactly in whichever of
        two equivalent forms moves less data (neither builds a (B, in, out) tensor):

        - narrow input (``in < out``, the first layer): scale the input by the gate,
          ``z = [a_1 h, ..., a_N h]`` (B, N * in), then one GEMM with the experts' weights
          stacked along the input, ``z @ [W^1; ...; W^N]`` = ``h (sum_n a_n W^n)``;
        - otherwise: one GEMM gives every expert's pre-activation on the shared input,
          ``P_n = h W^n`` (B, N, out), mixed by ``sum_n a_n P_n`` (a batched matmul).

        The bias term is ``a @ [B^1; ...; B^N]``. Shapes: ``x (B, in_dim), alpha (B, N) ->
        (B, 2 * act_dim)`` (linear output; the caller applies tanh to the mean).
        """
        h = x
        n = self.n_experts
        for i in range(self.n_layers):
            w = self.weights[i]  # (N, in, out)
            d_in, d_out = w.shape[1], w.shape[2]
            if d_in < d_out:
                a = alpha.to(h.dtype)
                z = (a.unsqueeze(-1) * h.unsqueeze(1)).reshape(-1, n * d_in)
                h = z @ w.reshape(n * d_in, d_out)
                a = a.to(h.dtype)
            else:
                pre = (h @ w.permute(1, 0, 2).reshape(d_in, n * d_out)).view(-1, n, d_out)
                a = alpha.to(pre.dtype)
                h = torch.bmm(a.unsqueeze(1), pre).squeeze(1)  # (B, out)
            h = h + a @ self.biases[i].to(h.dtype)
            if i < self.n_layers - 1:
                h = torch.relu(h)
        return h

    def literal_forward(self, x: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
        """Eq. 4-5 literally: materialise ``W_i = sum_n a_n W_i^n`` per sample (slow; tests)."""
        h = x
        for i in range(self.n_layers):
            w = torch.einsum("bn,nio->bio", alpha, self.weights[i])  # (B, in, out)
            b = alpha @ self.biases[i]  # (B, out)
            h = torch.bmm(h.unsqueeze(1), w).squeeze(1) + b
            if i < self.n_layers - 1:
                h = torch.relu(h)
        return h

    def all_outputs(self, x: torch.Tensor) -> torch.Tensor:
        """Every expert's own output: ``x (B, in_dim) -> (N, B, 2 * act_dim)``."""
        h = x.unsqueeze(0)  # (1, B, in) broadcasts over the experts
        for i in range(self.n_layers):
            h = torch.baddbmm(
                self.biases[i].unsqueeze(1).to(h.dtype),
                h.expand(self.n_experts, -1, -1) if i == 0 else h,
                self.weights[i].to(h.dtype),
            )
            if i < self.n_layers - 1:
                h = torch.relu(h)
        return h
