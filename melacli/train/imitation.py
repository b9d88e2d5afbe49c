"""Reference initialisation of a trotting expert: fit the actor to the reference gait first.

The paper's trotting expert imitates a reference trot through two reward terms (joint and
contact references, table S3). With SAC starting from a random actor, those terms are close to
zero for every action it tries (exp(-29.88 * sum of 12 squared errors) vanishes beyond ~0.2 rad
per joint), so the actor gets no signal towards the gait. Here the actor's deterministic
action ``tanh(mean(s))`` is first fitted by least squares to the reference gait's action
``ActionMap.to_action(q_ref(phase + lead))`` on states visited by replaying that gait with
noise (so nearby states are covered too, as in DART); SAC then improves the fitted policy.

``ImitationConfig.samples = 0`` (the ``paper`` preset) switches this off.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from pydantic import Field

from melacli.config import StrictModel
from melacli.env.config import EnvConfig


class ImitationConfig(StrictModel):
    """Supervised fit of a trotting actor to the reference gait before SAC (0 samples: off)."""

    samples: int = Field(0, ge=0, le=2_000_000, description="states collected (0: off)")
    updates: int = Field(3000, ge=1, le=1_000_000, description="gradient steps of the fit")
    batch_size: int = Field(256, ge=1, le=65536, description="states per gradient step")
    lr: float = Field(1e-3, gt=0, le=1.0, description="Adam learning rate of the fit")
    noise: float = Field(
        0.1, ge=0, le=2.0, description="pre-tanh action noise while collecting (covers states)"
    )
    lead_s: float = Field(
        0.08,
        ge=0,
        le=0.5,
        description="the reference is commanded this far ahead of the phase (s); 0.08 s makes "
        "the filtered, PD-tracked joints follow it best",
    )


def collect(
    env_cfg: EnvConfig,
    cfg: ImitationConfig,
    seed: int,
    turn: float = 0.0,
    spin: float = 0.0,
    stride: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Replay the reference gait (steering by ``turn``, ``spin`` and forward ``stride``, see
    ``ReferenceGait.joint_reference``, plus the env's heading-holding turn
    ``LocomotionEnv.reference_turn``) with noise; returns (observations (N, 25) float32 as
    the task masks them, target actions (N, 12) in (-1, 1)). In target following the env's
    own steered reference (``LocomotionEnv.reference_steer``: towards the goal, on the spot
    near it) is added instead, and every episode starts from the gait (no fall poses)."""
    from melacli.env.locomotion import LocomotionEnv

    env = LocomotionEnv(env_cfg.task, env_cfg)
    rng = np.random.default_rng(seed)
    amap, gait = env.action_map, env.gait
    obs_list: list[np.ndarray] = []
    act_list: list[np.ndarray] = []
    steered = env.spec_task.uses_goal
    start = {"pose": "gait"} if steered else None
    obs, _ = env.reset(seed=seed, options=start)
    episode = 0
    while len(obs_list) < cfg.samples:
        phase = env.phase + cfg.lead_s / gait.period
        if steered:
            st, t, s = env.reference_steer()
            q = gait.joint_reference(phase, turn + t, spin + s, stride * st)
        else:
            q = gait.joint_reference(phase, turn + env.reference_turn(), spin, stride)
        target = np.clip(amap.to_action(q), -0.995, 0.995)
        obs_list.append(obs)
        act_list.append(target)
        noisy = np.tanh(np.arctanh(target) + cfg.noise * rng.standard_normal(12))
        obs, _, term, trunc, _ = env.step(noisy.astype(np.float32))
        if term or trunc:
            episode += 1
            obs, _ = env.reset(seed=seed + episode, options=start)
    env.close()
    return np.asarray(obs_list, np.float32), np.asarray(act_list, np.float32)


def minibatch_fit(
    loss_of: Callable[[torch.Tensor], torch.Tensor],
    params: list[torch.Tensor],
    n: int,
    updates: int,
    batch_size: int,
    lr: float,
    seed: int,
) -> tuple[float, float]:
    """Adam on ``loss_of(indices)`` over ``updates`` random minibatches of ``n`` samples;
    returns the loss on all ``n`` before and after (deterministic in ``seed``)."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(params, lr=lr)
    with torch.no_grad():
        start = float(loss_of(torch.arange(n)))
    for _ in range(updates):
        loss = loss_of(torch.randint(0, n, (batch_size,), generator=gen))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        end = float(loss_of(torch.arange(n)))
    return start, end


def fit_actor(
    actor: torch.nn.Module,
    cfg: ImitationConfig,
    env_cfg: EnvConfig,
    seed: int,
    turn: float = 0.0,
    spin: float = 0.0,
    stride: float = 1.0,
) -> dict[str, Any]:
    """Fit ``actor``'s deterministic action to the reference gait (steering by ``turn``,
    ``spin`` and ``stride``) in place; returns figures (``imitation/loss_start``,
    ``imitation/loss_end``: mean squared action error, and ``imitation/samples``).
    Deterministic in ``seed``."""
    obs, target = collect(env_cfg, cfg, seed, turn, spin, stride)
    x, y = torch.from_numpy(obs), torch.from_numpy(target)

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        mean, _, _ = actor(x[idx])
        return torch.mean((torch.tanh(mean) - y[idx]) ** 2)

    params = [p for p in actor.parameters() if p.requires_grad]
    return _fit_figures(loss_of, params, len(x), cfg, seed)


def _fit_figures(
    loss_of: Callable[[torch.Tensor], torch.Tensor],
    params: list[torch.Tensor],
    n: int,
    cfg: ImitationConfig,
    seed: int,
) -> dict[str, Any]:
    """:func:`minibatch_fit` with ``cfg``'s steps, checked for divergence; returns the
    figures (``imitation/samples``, ``imitation/loss_start``, ``imitation/loss_end``)."""
    start, end = minibatch_fit(loss_of, params, n, cfg.updates, cfg.batch_size, cfg.lr, seed)
    if not math.isfinite(end):
        raise RuntimeError("imitation: the fit diverged (non-finite loss)")
    return {"imitation/samples": n, "imitation/loss_start": start, "imitation/loss_end": end}


def fit_actor_in_blend(
    actor: torch.nn.Module,
    base: torch.nn.Module,
    cfg: ImitationConfig,
    env_cfg: EnvConfig,
    seed: int,
    shares: tuple[float, ...],
    turn: float = 0.0,
    spin: float = 0.0,
    stride: float = 1.0,
) -> dict[str, Any]:
    """Fit ``actor`` in place so that its parameter blend with ``base`` (same architecture,
    held fixed), ``s * theta_actor + (1 - s) * theta_base`` for each share ``s`` in ``shares``,
    acts like the reference gait steering by ``s * turn`` and ``s * spin`` (forward stride
    ``stride``): a gate that gives the fitted network the share ``s`` then turns at ``s`` of
    the full rate, instead of losing the turn the moment another network is blended in
    (a MELA blend is linear in the parameters, not in the action).

    Each share gets ``cfg.samples // len(shares)`` states of its own replayed reference
    (:func:`collect`, seed ``seed + k``); every gradient step sees all shares. Returns the
    figures of :func:`fit_actor` (losses over all shares)."""
    from torch.func import functional_call

    per = max(1, cfg.samples // len(shares))
    sub = cfg.model_copy(update={"samples": per})
    xs, ys, ks = [], [], []
    for k, s in enumerate(shares):
        obs, target = collect(env_cfg, sub, seed + k, s * turn, s * spin, stride)
        xs.append(torch.from_numpy(obs))
        ys.append(torch.from_numpy(target))
        ks.append(torch.full((len(obs),), k))
    x, y, level = torch.cat(xs), torch.cat(ys), torch.cat(ks)
    fixed = {n: p.detach().clone() for n, p in base.named_parameters()}
    names = [n for n, p in actor.named_parameters() if p.requires_grad]
    own = dict(actor.named_parameters())

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        total = torch.zeros(())
        for k, s in enumerate(shares):
            rows = idx[level[idx] == k]
            if len(rows) == 0:
                continue
            blended = {n: s * own[n] + (1.0 - s) * fixed[n] for n in names}
            mean, _, _ = functional_call(actor, blended, (x[rows],))
            total = total + torch.sum((torch.tanh(mean) - y[rows]) ** 2) / mean.shape[-1]
        return total / len(idx)

    return _fit_figures(loss_of, [own[n] for n in names], len(x), cfg, seed)
