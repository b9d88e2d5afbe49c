"""Trotting copies fitted to a reference trot before the stage-2 gate is fitted.

With ``gate_init.steer`` (and a turn, spin or ``steer_goal``) trotting copies N/2 and N/2 + 1
become the trotting expert fitted to the reference trot steering left and right
(:func:`fit_steering_copies`); with ``gate_init.stop_copy`` copy N/2 + 2 becomes it fitted to
the reference trot in place (:func:`fit_stop_copy`). Each fit is the supervised imitation of
:mod:`melacli.train.imitation`. The gate's own fit (:mod:`melacli.train.gate_init`) then
decides when each copy leads.
"""

from __future__ import annotations

import copy
from typing import TYPE_CHECKING, Any

from melacli.env import layout
from melacli.env.config import EnvConfig
from melacli.train.imitation import ImitationConfig, fit_actor, fit_actor_in_blend

if TYPE_CHECKING:
    from melacli.train.gate_init import GateInitConfig


def fit_steering_copies(
    actor: Any,
    cfg: GateInitConfig,
    env_cfg: EnvConfig,
    trotting: Any,
    seed: int,
    trot_goal_m: float = 0.0,
) -> tuple[tuple[Any, Any], dict[str, float]]:
    """Replace trotting copies N/2 and N/2 + 1 by the trotting expert fitted (as in
    :mod:`melacli.train.imitation`) to the reference trot steering left (``+steer_turn``,
    ``+steer_spin``, forward stride ``steer_stride``) and right (the negatives); returns the
    two fitted networks (left, right; eval mode, no gradients) and each fit's start and end
    loss. The fit's trotting env shows the goal ahead the expert saw in stage 1
    (``trot_goal_m``); with ``steer_goal`` the fit runs on the co-training task instead
    (target following's own steered reference, :func:`melacli.train.imitation.collect`)."""
    half = actor.n_experts // 2
    trot_env = _fit_env(cfg, env_cfg, trot_goal_m, cfg.steer_goal)
    icfg = ImitationConfig(samples=cfg.steer_samples)
    out: dict[str, float] = {}
    fitted: list[Any] = []
    sides = ((half, "left", 1.0), (half + 1, "right", -1.0))
    for slot, side, sign in sides:
        expert = copy.deepcopy(trotting).train()
        for p in expert.parameters():
            p.requires_grad_(True)
        steer = (sign * cfg.steer_turn, sign * cfg.steer_spin, cfg.steer_stride)
        if cfg.steer_blend:  # never with steer_goal (the config refuses the pair)
            fit = fit_actor_in_blend(
                expert, trotting, icfg, trot_env, seed + slot, cfg.steer_blend, *steer
            )
        else:
            fit = fit_actor(expert, icfg, trot_env, seed + slot, *steer)
        actor.load_expert(
            slot, expert.net, expert.expert_in.indices, layout.goal_ahead(trot_goal_m)
        )
        out[f"gate_init/steer_{side}_loss_start"] = fit["imitation/loss_start"]
        out[f"gate_init/steer_{side}_loss_end"] = fit["imitation/loss_end"]
        fitted.append(expert.eval().requires_grad_(False))
    return (fitted[0], fitted[1]), out


def _fit_env(cfg: GateInitConfig, env_cfg: EnvConfig, trot_goal_m: float, own: bool) -> EnvConfig:
    """The env a trotting copy is fitted on: the co-training task itself (``own``), else
    trotting with the goal ahead of stage 1 (``trot_goal_m``); without ``steer_hold`` the
    reference has no heading-holding turn."""
    update: dict[str, Any] = {} if own else {"task": "trotting", "trot_goal_m": trot_goal_m}
    if not cfg.steer_hold:
        update["gait"] = env_cfg.gait.model_copy(update={"heading_gain": 0.0})
    return env_cfg.model_copy(update=update)


def fit_stop_copy(
    actor: Any,
    cfg: GateInitConfig,
    env_cfg: EnvConfig,
    trotting: Any,
    seed: int,
    trot_goal_m: float = 0.0,
) -> tuple[Any, dict[str, float]]:
    """``stop_copy``: replace trotting copy N/2 + 2 (specialise's near-goal copy) by the
    trotting expert fitted to the reference trot on the spot (forward stride ``stop_stride``,
    no turn or spin) on the trotting env of :func:`fit_steering_copies`; with ``stop_spin``
    instead on target following's own reference with every goal near (turning towards it on
    the spot, ``env.gait.spin_rate`` = ``stop_spin``, ``spin_stride`` = ``stop_stride``;
    the copy reads the goal, as with ``steer_goal``); returns the fitted
    network (eval mode, no gradients) and the fit's start and end loss (mean squared action
    error)."""
    slot = actor.n_experts // 2 + 2
    expert = copy.deepcopy(trotting).train().requires_grad_(True)
    icfg = ImitationConfig(samples=cfg.steer_samples)
    if cfg.stop_spin > 0:  # target following's own reference, turning on the spot near goals
        gait = env_cfg.gait.model_copy(
            update={"spin_rate": cfg.stop_spin, "spin_stride": cfg.stop_stride}
        )
        env = env_cfg.model_copy(update={"goal_near_share": 1.0, "gait": gait})
        fit = fit_actor(expert, icfg, env, seed + slot)
    else:
        env = _fit_env(cfg, env_cfg, trot_goal_m, own=False)
        fit = fit_actor(expert, icfg, env, seed + slot, stride=cfg.stop_stride)
    actor.load_expert(slot, expert.net, expert.expert_in.indices, layout.goal_ahead(trot_goal_m))
    figures = {
        "gate_init/stop_loss_start": fit["imitation/loss_start"],
        "gate_init/stop_loss_end": fit["imitation/loss_end"],
    }
    return expert.eval().requires_grad_(False), figures
