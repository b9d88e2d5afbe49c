"""Plain fully connected blocks: the stage-1 expert policy network and the log-std squash.

The expert network is the paper's 2x256 ReLU MLP (Fig. 6A). Its last layer outputs
``2 * act_dim`` numbers: the pre-tanh mean of the Gaussian and a raw log-std, which
:func:`squash_log_std` maps smoothly into ``[log_std_min, log_std_max]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from melacli.nets import fused

LOG_STD_MIN = math.log(0.2)
"""Lower bound of the policy log-std (authors' logs: sigma in [0.2, 0.5])."""
LOG_STD_MAX = math.log(0.5)
"""Upper bound of the policy log-std; also the initial value (authors' logs)."""
LOG_STD_INIT_MARGIN = 0.02
"""Initial log-std sits this fraction of the bound range below ``log_std_max``."""


def squash_log_std(raw: torch.Tensor, log_std_min: float, log_std_max: float) -> torch.Tensor:
    """Map a raw network output (any real) smoothly into ``[log_std_min, log_std_max]``.

    ``log_std = min + (max - min) * sigmoid(raw)``; shape is kept, e.g. (B, act_dim).
    """
    return log_std_min + (log_std_max - log_std_min) * torch.sigmoid(raw)


def raw_log_std_init(log_std_min: float, log_std_max: float) -> float:
    """The raw output whose squash is ``LOG_STD_INIT_MARGIN`` of the range below the maximum."""
    frac = 1.0 - LOG_STD_INIT_MARGIN
    return math.log(frac / (1.0 - frac))


class MLP(nn.Module):
    """ReLU multi-layer perceptron ``in_dim -> hidden... -> out_dim`` (linear output).

    Shapes: ``forward(x: (B, in_dim)) -> (B, out_dim)``. Under CPU bf16 autocast the forward
    without gradients runs through :mod:`melacli.nets.fused` (same numbers, faster).
    """

    def __init__(self, in_dim: int, hidden: tuple[int, ...], out_dim: int) -> None:
        super().__init__()
        sizes = (in_dim, *hidden, out_dim)
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.in_dim = in_dim
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if fused.applies(x):
            return fused.fused_mlp(x, self.layers)  # type: ignore[arg-type]
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x


class ExpertMLP(MLP):
    """One expert policy network (paper Fig. 6A): ``in_dim -> 2x256 ReLU -> 2 * act_dim``.

    The output is ``[mean_pre_tanh (act_dim), raw_log_std (act_dim)]``; the raw log-std bias
    starts near ``log_std_max`` after the squash (initial sigma about 0.5).
    """

    def __init__(
        self,
        in_dim: int,
        act_dim: int,
        hidden: tuple[int, ...] = (256, 256),
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
    ) -> None:
        super().__init__(in_dim, hidden, 2 * act_dim)
        self.act_dim = act_dim
        self.hidden = tuple(hidden)
        last = self.layers[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.bias[act_dim:].fill_(raw_log_std_init(log_std_min, log_std_max))


@torch.no_grad()
def with_inputs(
    expert: ExpertMLP, src: list[int], dst: list[int], fixed: dict[int, float] | None = None
) -> ExpertMLP:
    """A copy of ``expert`` (which reads ``obs[src]``) that reads ``obs[dst]`` instead.

    The first layer's columns are moved to their indices' new places and the inputs new in
    ``dst`` get zero weights, so the copy computes exactly the same outputs as ``expert``
    whatever those new inputs hold until it is trained. An index of ``src`` missing from
    ``dst`` must have a value in ``fixed``: its column times that value moves into the first
    layer's bias, so the copy acts as ``expert`` does with that input held there.
    """
    fixed = fixed or {}
    missing = sorted(set(src) - set(dst) - set(fixed))
    if missing:
        raise ValueError(f"the expert reads observation entries {missing} the new inputs lack")
    first = expert.layers[0]
    assert isinstance(first, nn.Linear)
    if first.in_features != len(src):
        raise ValueError(f"the expert has {first.in_features} inputs, not len(src) = {len(src)}")
    out = ExpertMLP(len(dst), expert.act_dim, expert.hidden)
    for k, (new, old) in enumerate(zip(out.layers, expert.layers, strict=True)):
        assert isinstance(new, nn.Linear) and isinstance(old, nn.Linear)
        if k == 0:
            new.weight.zero_()
            kept = [j for j, i in enumerate(src) if i in dst]
            new.weight[:, [dst.index(src[j]) for j in kept]] = old.weight[:, kept]
            new.bias.copy_(old.bias)
            for j, i in enumerate(src):
                if i not in dst:
                    new.bias.add_(old.weight[:, j] * fixed[i])
        else:
            new.weight.copy_(old.weight)
            new.bias.copy_(old.bias)
    return out.to(first.weight.device)
