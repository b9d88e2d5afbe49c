"""The interface every policy (actor) shares, and the single-expert actor of stage 1.

Every actor takes the *full* environment observation (B, OBS_DIM) and picks its own inputs:
the expert networks read ``obs[:, expert_index]`` (default ``layout.EXPERT_SLICE``, 23 entries)
and a gate reads ``obs[:, gate_index]`` (default ``layout.GATE_INDEX``, 11 entries). It returns
an :class:`ActorOutput`: the Gaussian's pre-tanh mean (B, act_dim), its log-std (B, act_dim),
already squashed into ``[log_std_min, log_std_max]``, and the gate weights (B, N) or ``None``.
The deterministic action is ``tanh(mean)`` in [-1, 1].
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from melacli.env import layout
from melacli.nets.mlp import LOG_STD_MAX, LOG_STD_MIN, ExpertMLP, squash_log_std

Index = slice | Sequence[int] | np.ndarray


class ActorOutput(NamedTuple):
    """What an actor returns; a tuple, so ``mean, log_std, gate = actor(obs)`` works."""

    mean: torch.Tensor
    """(B, act_dim) pre-tanh mean of the Gaussian."""
    log_std: torch.Tensor
    """(B, act_dim) log standard deviation, inside the configured bounds."""
    gate: torch.Tensor | None
    """(B, n_experts) gate weights (softmax), or None for a single expert."""


def index_list(index: Index) -> list[int]:
    """Observation indices as a plain list of ints (JSON-friendly)."""
    if isinstance(index, slice):
        return list(range(index.start or 0, index.stop, index.step or 1))
    return [int(i) for i in index]


class ObsSelect(nn.Module):
    """Select observation entries: ``(B, obs_dim) -> (B, len(index))``.

    A contiguous index becomes a slice (a view); any other becomes a gather.
    """

    def __init__(self, index: Index) -> None:
        super().__init__()
        idx = index_list(index)
        self.size = len(idx)
        self.indices = idx
        lo = idx[0] if idx else 0
        self._slice: slice | None = None
        if idx == list(range(lo, lo + len(idx))):
            self._slice = slice(lo, lo + len(idx))
        self._index: torch.Tensor
        self.register_buffer("_index", torch.tensor(idx, dtype=torch.long), persistent=False)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        if self._slice is not None:
            return obs[..., self._slice]
        return obs.index_select(-1, self._index)


class Actor(nn.Module):
    """Base class: holds the log-std bounds, the input selections and a rebuild ``spec``."""

    arch: str = ""
    n_experts: int = 1

    def __init__(
        self,
        act_dim: int,
        expert_index: Index,
        log_std_min: float,
        log_std_max: float,
    ) -> None:
        super().__init__()
        if not log_std_min < log_std_max:
            raise ValueError(f"log_std_min {log_std_min} must be below log_std_max {log_std_max}")
        self.act_dim = act_dim
        self.log_std_min = float(log_std_min)
        self.log_std_max = float(log_std_max)
        self.expert_in = ObsSelect(expert_index)
        self.spec: dict[str, Any] = {}

    def split_output(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, 2 * act_dim) network output -> (mean_pre_tanh, log_std), each (B, act_dim).

        A bf16 raw log-std half is made contiguous before the squash: elementwise ops on a
        strided bf16 slice take ~3x as long here, with the same values. (An fp32 slice stays as
        it is: there the contiguous kernel rounds differently from the strided one.)"""
        mean, raw = out[..., : self.act_dim], out[..., self.act_dim :]
        if raw.dtype == torch.bfloat16:
            raw = raw.contiguous()
        return mean, squash_log_std(raw, self.log_std_min, self.log_std_max)

    def forward(self, obs: torch.Tensor) -> ActorOutput:  # pragma: no cover - abstract
        raise NotImplementedError

    @torch.no_grad()
    def deterministic(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) -> tanh(mean) (B, act_dim) in [-1, 1]."""
        return torch.tanh(self(obs).mean)


class ExpertActor(Actor):
    """A single expert policy (stage 1): ``tanh``-Gaussian from one :class:`ExpertMLP`.

    Shapes: ``forward(obs: (B, obs_dim)) -> ActorOutput(mean (B, A), log_std (B, A), None)``.
    """

    arch = "expert"

    def __init__(
        self,
        act_dim: int = layout.ACT_DIM,
        hidden: tuple[int, ...] = (256, 256),
        log_std_min: float = LOG_STD_MIN,
        log_std_max: float = LOG_STD_MAX,
        expert_index: Index = layout.EXPERT_SLICE,
    ) -> None:
        super().__init__(act_dim, expert_index, log_std_min, log_std_max)
        self.net = ExpertMLP(self.expert_in.size, act_dim, hidden, log_std_min, log_std_max)

    def forward(self, obs: torch.Tensor) -> ActorOutput:
        mean, log_std = self.split_output(self.net(self.expert_in(obs)))
        return ActorOutput(mean, log_std, None)
