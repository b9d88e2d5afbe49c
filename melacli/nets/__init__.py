"""Networks: expert MLPs, the gate, the MELA and MoE actors, twin Q critics.

Build an actor by architecture name with :func:`build_actor`; every actor has a JSON-friendly
``spec`` so ``build_actor(**actor.spec)`` rebuilds the same structure from a run folder.

May import only :mod:`melacli.env.layout` (the observation layout) besides torch.
"""

from __future__ import annotations

from typing import Any

import torch

from melacli.env import layout
from melacli.nets.actor import Actor, ActorOutput, ExpertActor, Index, index_list
from melacli.nets.bank import ExpertBank
from melacli.nets.critic import TwinQ
from melacli.nets.gate import GateNet
from melacli.nets.mela import GatedExpertsActor, MelaActor
from melacli.nets.mlp import LOG_STD_MAX, LOG_STD_MIN, MLP, ExpertMLP, squash_log_std
from melacli.nets.moe import MoeActor

ARCHITECTURES = ("expert", "mela", "moe")
"""Actor architecture names accepted by :func:`build_actor`."""

__all__ = [
    "ARCHITECTURES",
    "LOG_STD_MAX",
    "LOG_STD_MIN",
    "MLP",
    "Actor",
    "ActorOutput",
    "ExpertActor",
    "ExpertBank",
    "ExpertMLP",
    "GateNet",
    "GatedExpertsActor",
    "MelaActor",
    "MoeActor",
    "TwinQ",
    "build_actor",
    "squash_log_std",
]


def build_actor(
    arch: str,
    *,
    n_experts: int = 8,
    expert_hidden: tuple[int, ...] | list[int] = (256, 256),
    gate_hidden: tuple[int, ...] | list[int] = (128, 128),
    log_std_min: float = LOG_STD_MIN,
    log_std_max: float = LOG_STD_MAX,
    act_dim: int = layout.ACT_DIM,
    expert_index: Index = layout.EXPERT_SLICE,
    gate_index: Index = layout.GATE_INDEX,
    seed: int | None = None,
) -> Actor:
    """Build an ``'expert'``, ``'mela'`` or ``'moe'`` actor; ``seed`` fixes its initial weights.

    ``n_experts``, ``gate_hidden`` and ``gate_index`` are ignored for ``'expert'``. The result's
    ``spec`` holds these arguments (seed excluded) in JSON-friendly form.
    """
    if arch not in ARCHITECTURES:
        raise ValueError(f"unknown actor architecture '{arch}'; choose one of {ARCHITECTURES}")
    spec: dict[str, Any] = {
        "arch": arch,
        "expert_hidden": [int(h) for h in expert_hidden],
        "log_std_min": float(log_std_min),
        "log_std_max": float(log_std_max),
        "act_dim": int(act_dim),
        "expert_index": index_list(expert_index),
    }
    if arch != "expert":
        spec |= {
            "n_experts": int(n_experts),
            "gate_hidden": [int(h) for h in gate_hidden],
            "gate_index": index_list(gate_index),
        }
    with torch.random.fork_rng(devices=[]):
        if seed is not None:
            torch.manual_seed(seed)
        actor: Actor
        if arch == "expert":
            actor = ExpertActor(
                act_dim, tuple(expert_hidden), log_std_min, log_std_max, expert_index
            )
        else:
            cls = MelaActor if arch == "mela" else MoeActor
            actor = cls(
                n_experts,
                act_dim,
                tuple(expert_hidden),
                tuple(gate_hidden),
                log_std_min,
                log_std_max,
                expert_index,
                gate_index,
            )
    actor.spec = spec
    return actor
