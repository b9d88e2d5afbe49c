"""Soft Actor-Critic with the MELA smoothing loss (paper note S2, eq. 1; table S7).

The config is :class:`melacli.train.sacconfig.SACConfig` (re-exported here). :class:`SAC`
owns the twin critics, their targets, the optimisers and the temperature, and performs one
:meth:`SAC.update` on a batch from :class:`melacli.train.replay.ReplayBuffer`. The
tanh-Gaussian policy's sample and log-prob and the losses (:func:`critic_loss`,
:func:`actor_loss` with :func:`smoothing_loss`, :func:`alpha_loss`, the gate's
:func:`gate_balance_loss`) are in :mod:`melacli.train.losses`; the device, allocator and
fused-Adam step in :mod:`melacli.train.optim`.

Batches are dicts of tensors: ``obs`` (B, obs_dim), ``action`` (B, act_dim) in [-1, 1],
``reward`` (B,), ``next_obs`` (B, obs_dim), ``done`` (B,) = 1.0 only on a *true* termination
(a time-limit truncation is stored with done = 0, so its value is bootstrapped).
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
import torch

from melacli.env import layout
from melacli.env.robot import ACTION_HIGH, ACTION_LOW
from melacli.nets import Actor, TwinQ, build_actor
from melacli.nets.critic import stack_legacy_critic_opt_state
from melacli.train.augment import Mirror
from melacli.train.losses import (
    _pre_tanh_sample,
    actor_loss,
    alpha_loss,
    alpha_loss_grad,
    critic_loss,
    gate_balance_loss,
    gate_prior_loss,
    sample_action,
    smoothing_loss,
)
from melacli.train.optim import (
    adam_step,
    clear_grads,
    native_bf16,
    resolve_device,
    tune_cpu_allocator,
)
from melacli.train.sacconfig import Hidden, SACConfig

__all__ = [
    "SAC",
    "SACConfig",
    "Hidden",
    "make_actor",
    "gate_balance_loss",
    "gate_prior_loss",
]


def make_actor(cfg: SACConfig, arch: str, n_experts: int = 8, seed: int | None = None) -> Actor:
    """Build an ``'expert'`` | ``'mela'`` | ``'moe'`` actor with the config's sizes and bounds."""
    return build_actor(
        arch,
        n_experts=n_experts,
        expert_hidden=cfg.actor_hidden,
        gate_hidden=cfg.gate_hidden,
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
        expert_index=cfg.expert_index,
        gate_index=cfg.gate_index,
        seed=seed,
    )


# --------------------------------------------------------------------------------------------
# The agent
# --------------------------------------------------------------------------------------------


def _actor_groups(actor: Actor, cfg: SACConfig) -> list[dict[str, Any]]:
    """The actor's Adam parameter groups: the experts at ``lr * actor_lr_scale``, the gate (if
    any) at ``lr * gate_lr_scale``; one group when both rates are equal."""
    gate = getattr(actor, "gate", None)
    lr = cfg.lr * cfg.actor_lr_scale
    if gate is None or cfg.gate_lr_scale == cfg.actor_lr_scale:
        return [{"params": list(actor.parameters()), "lr": lr}]
    ids = {id(p) for p in gate.parameters()}
    rest = [p for p in actor.parameters() if id(p) not in ids]
    gate_lr = cfg.lr * cfg.gate_lr_scale
    return [{"params": rest, "lr": lr}, {"params": list(gate.parameters()), "lr": gate_lr}]


def _adam(
    params: Iterable[torch.Tensor] | list[dict[str, Any]],
    cfg: SACConfig,
    device: torch.device,
    weight_decay: float,
) -> torch.optim.Adam:
    kwargs: dict[str, Any] = {"lr": cfg.lr, "weight_decay": weight_decay}
    if cfg.fused_adam:
        kwargs["fused"] = True
    else:
        kwargs["foreach"] = device.type != "cpu"  # plain for-loop Adam on CPU: the baseline
    return torch.optim.Adam(params, **kwargs)


class SAC:
    """Soft Actor-Critic around any :class:`melacli.nets.Actor` (expert, MELA or MoE).

    ``action_low`` / ``action_high`` (rad) and ``joint_pos_slice`` (where the measured joint
    positions sit in the observation) define the smoothing loss; they default to the robot's.
    Pass ``joint_pos_slice=None`` (or ``smoothing_coef = 0``) to switch the term off.
    """

    def __init__(
        self,
        cfg: SACConfig,
        actor: Actor,
        obs_dim: int = layout.OBS_DIM,
        act_dim: int = layout.ACT_DIM,
        device: str | None = None,
        seed: int = 0,
        action_low: np.ndarray | None = ACTION_LOW,
        action_high: np.ndarray | None = ACTION_HIGH,
        joint_pos_slice: slice | None = layout.JOINT_POS_SLICE,
        goal_slice: slice | None = layout.FIELDS["goal"],
    ) -> None:
        self.cfg = cfg
        self.device = resolve_device(device if device is not None else cfg.device)
        if self.device.type == "cpu":
            tune_cpu_allocator()
        self.bf16 = bool(cfg.autocast_bf16) and native_bf16(self.device)
        """Whether the update runs under bf16 autocast: ``sac.autocast_bf16`` where the device
        has native bf16 (:func:`melacli.train.optim.native_bf16`), fp32 elsewhere."""
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        if actor.act_dim != act_dim:
            raise ValueError(f"actor outputs {actor.act_dim} actions, SAC expects {act_dim}")
        bounds = (actor.log_std_min, actor.log_std_max)
        if not np.allclose(bounds, (cfg.log_std_min, cfg.log_std_max)):
            raise ValueError(
                f"actor log-std bounds {bounds} differ from the config's "
                f"({cfg.log_std_min}, {cfg.log_std_max}); build it with make_actor(cfg, ...)"
            )
        self.actor = actor.to(self.device)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.critic = TwinQ(obs_dim, act_dim, tuple(cfg.critic_hidden)).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.tensor(
            math.log(cfg.init_alpha), device=self.device, requires_grad=True
        )
        self.target_entropy = (
            float(-act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        )
        self.actor_opt = _adam(_actor_groups(self.actor, cfg), cfg, self.device, cfg.weight_decay)
        self.critic_opt = _adam(self.critic.parameters(), cfg, self.device, cfg.weight_decay)
        self.alpha_opt = _adam([self.log_alpha], cfg, self.device, 0.0)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        # acting draws its own noise, so acting and updating may run in different threads
        self.act_generator = torch.Generator(device=self.device)
        self.act_generator.manual_seed(seed + 1_000_003)
        self.smoothing_on = cfg.smoothing_coef > 0 and joint_pos_slice is not None
        self.joint_pos_slice = joint_pos_slice
        if self.smoothing_on:
            if action_low is None or action_high is None:
                raise ValueError("smoothing loss needs action_low and action_high")
            self.action_low = torch.as_tensor(action_low, dtype=torch.float32, device=self.device)
            self.action_high = torch.as_tensor(action_high, dtype=torch.float32, device=self.device)
        # the prior term keeps the actor near where it started (e.g. the stage-1 experts) while
        # the fresh critics learn the new task; the frozen copy is saved with the checkpoint
        self.prior: Actor | None = None
        if cfg.gate_prior > 0 and not hasattr(self.actor, "gate_weights"):
            raise ValueError("sac.gate_prior needs a gated actor (mela or moe)")
        if cfg.prior_coef > 0 or cfg.gate_prior > 0:
            self.prior = copy.deepcopy(self.actor).requires_grad_(False)
        self._prior_mirror: Mirror | None = None
        if cfg.prior_symmetric:
            if (obs_dim, act_dim) != (layout.OBS_DIM, layout.ACT_DIM):
                raise ValueError("sac.prior_symmetric needs the robot's observation and action")
            self._prior_mirror = Mirror(0.0, self.device)
        if cfg.prior_free_goal_m > 0 and (goal_slice is None or goal_slice.stop > obs_dim):
            raise ValueError("sac.prior_free_goal_m needs the goal in the observation")
        self.goal_slice = goal_slice
        self.n_updates = 0
        self._update_credit = 0.0
        self._critic_params: list[torch.Tensor] = list(self.critic.parameters())
        self._actor_params: list[torch.Tensor] = list(self.actor.parameters())
        self._target_params: list[torch.Tensor] = list(self.critic_target.parameters())

    # ---------------------------------------------------------------------------- helpers

    @property
    def alpha(self) -> torch.Tensor:
        return self.log_alpha.detach().exp()

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.bf16:
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _policy(
        self, obs: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Actor forward (autocast if on) -> fp32 (action, log_prob, mean_action, gate)."""
        with self._autocast():
            mean, log_std, gate = self.actor(obs)
        mean, log_std = mean.float(), log_std.float()
        action, log_prob = sample_action(mean, log_std, self.generator)
        return action, log_prob, mean, gate

    def _q(
        self, critic: TwinQ, obs: torch.Tensor, action: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        with self._autocast():
            q1, q2 = critic(obs, action)
        return q1.float(), q2.float()

    @contextlib.contextmanager
    def _frozen_critic(self) -> Iterator[None]:
        """Skip critic weight gradients while the actor loss back-propagates through Q."""
        for p in self._critic_params:
            p.requires_grad_(False)
        try:
            yield
        finally:
            for p in self._critic_params:
                p.requires_grad_(True)

    def num_updates_for(self, env_steps: int) -> int:
        """Updates owed for ``env_steps`` new transitions at ``updates_per_step`` (carries)."""
        self._update_credit += env_steps * self.cfg.updates_per_step
        n = int(self._update_credit)
        self._update_credit -= n
        return n

    # ---------------------------------------------------------------------------- acting

    @torch.no_grad()
    def act(
        self, obs: np.ndarray, deterministic: bool = False, actor: Actor | None = None
    ) -> np.ndarray:
        """Actions in [-1, 1] for ``obs`` (B, obs_dim) or (obs_dim,); same leading shape out.

        ``actor``: act with this network instead of the learner's (e.g. a copy used while the
        learner updates in another thread); the noise comes from ``act_generator`` either way.
        """
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=self.device)
        single = x.dim() == 1
        if single:
            x = x.unsqueeze(0)
        mean, log_std, _ = (actor if actor is not None else self.actor)(x)
        if deterministic:
            a = torch.tanh(mean)
        else:
            a = torch.tanh(_pre_tanh_sample(mean, log_std, self.act_generator))  # no log-prob
        out = a.cpu().numpy().astype(np.float32)
        return out[0] if single else out

    # ---------------------------------------------------------------------------- learning

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One SAC update: critics, actor (with smoothing), temperature, target critics."""
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        reward, done = batch["reward"], batch["done"]
        alpha = self.alpha

        # critics: soft Bellman target from the target networks (note S2, eq. 2)
        with torch.no_grad():
            next_action, next_log_prob, _, _ = self._policy(next_obs)
            tq1, tq2 = self._q(self.critic_target, next_obs, next_action)
            soft_value = torch.min(tq1, tq2) - alpha * next_log_prob
            target = reward + self.cfg.gamma * (1.0 - done) * soft_value
        q1, q2 = self._q(self.critic, obs, action)
        loss_q = critic_loss(q1, q2, target)
        clear_grads(self._critic_params)
        loss_q.backward()
        adam_step(self.critic_opt)

        if self.n_updates < self.cfg.actor_delay:
            return self._critic_only_tail(loss_q, q1)

        # actor: maximise min-Q plus entropy, minus the smoothing loss (eq. 1)
        new_action, log_prob, mean, gate = self._policy(obs)
        with self._frozen_critic():
            pq1, pq2 = self._q(self.critic, obs, new_action)
        if self.smoothing_on:
            assert self.joint_pos_slice is not None
            loss_s = smoothing_loss(
                torch.tanh(mean), obs[:, self.joint_pos_slice], self.action_low, self.action_high
            )
        else:
            loss_s = torch.zeros((), device=self.device)
        loss_pi = actor_loss(log_prob, torch.min(pq1, pq2), alpha, loss_s, self.cfg.smoothing_coef)
        if gate is not None and self.cfg.gate_balance > 0:
            loss_pi = loss_pi + self.cfg.gate_balance * gate_balance_loss(gate)
        coef = self.prior_weight()
        if coef > 0:
            loss_pi = loss_pi + coef * self._prior_loss(obs, mean)
        loss_g = None
        if gate is not None and self.cfg.gate_prior > 0:
            assert self.prior is not None
            with torch.no_grad(), self._autocast():
                prior_gate = self.prior.gate_weights(obs)  # type: ignore[operator]
            loss_g = gate_prior_loss(gate, prior_gate)
            loss_pi = loss_pi + self.cfg.gate_prior * loss_g
        clear_grads(self._actor_params)
        loss_pi.backward()
        adam_step(self.actor_opt)

        # temperature: Adam on log_alpha with the loss's gradient written out
        with torch.no_grad():
            loss_a = alpha_loss(self.log_alpha, log_prob, self.target_entropy)
            self.log_alpha.grad = alpha_loss_grad(log_prob, self.target_entropy)
        adam_step(self.alpha_opt)

        # target critics: theta' <- (1 - tau) theta' + tau theta
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._critic_params, self.cfg.tau)
        self.n_updates += 1

        metrics = {
            "loss/critic": loss_q.detach(),
            "loss/actor": loss_pi.detach(),
            "loss/smoothing": loss_s.detach(),
            "loss/alpha": loss_a.detach(),
            "alpha": self.alpha,
            "entropy": -log_prob.detach().mean(),
            "q/mean": q1.detach().mean(),
        }
        if gate is not None:
            metrics["gate/max_mean"] = gate.detach().float().max(-1).values.mean()
        if loss_g is not None:
            metrics["loss/gate_prior"] = loss_g.detach()
        values = torch.stack([v.float() for v in metrics.values()]).cpu().tolist()
        return dict(zip(metrics, values))

    def prior_weight(self) -> float:
        """The prior term's weight at this update (falls linearly over ``prior_updates`` actor
        updates, counted from the end of ``actor_delay``)."""
        c = self.cfg
        if self.prior is None:
            return 0.0
        if c.prior_coef == 0:
            return 0.0
        if c.prior_updates == 0:
            return c.prior_coef
        done = max(0, self.n_updates - c.actor_delay)
        return c.prior_coef * max(0.0, 1.0 - done / c.prior_updates)

    def _prior_loss(self, obs: torch.Tensor, mean: torch.Tensor) -> torch.Tensor:
        """mean_b sum_j (tanh mu(s)_j - target(s)_j)^2: distance of the deterministic action
        from the initial actor's on the batch (B, act_dim), in squared action units; the
        target is tanh mu_prior(s), or with ``sac.prior_symmetric`` its mirror-symmetric part
        (tanh mu_prior(s) + M tanh mu_prior(M s)) / 2. With ``sac.prior_free_goal_m`` r > 0
        a state whose observed goal (``goal_slice``, m) is within r counts 0 (still in the
        batch mean, so the far states' weight is the same as without it)."""
        assert self.prior is not None
        m = self._prior_mirror
        with torch.no_grad(), self._autocast():
            both = obs if m is None else torch.cat([obs, m.obs(obs)])
            prior_mean = self.prior(both)[0]
        target = torch.tanh(prior_mean.float())
        if m is not None:
            n = obs.shape[0]
            target = 0.5 * (target[:n] + m.action(target[n:]))
        dist2 = (torch.tanh(mean) - target).pow(2).sum(-1)
        r = self.cfg.prior_free_goal_m
        if r > 0:
            assert self.goal_slice is not None
            far = obs[:, self.goal_slice].float().pow(2).sum(-1) > r * r
            dist2 = dist2 * far
        return dist2.mean()

    def _critic_only_tail(self, loss_q: torch.Tensor, q1: torch.Tensor) -> dict[str, float]:
        """End of an update during ``actor_delay``: target critics only (actor, temperature
        frozen); the actor's metrics are reported as 0."""
        with torch.no_grad():
            torch._foreach_lerp_(self._target_params, self._critic_params, self.cfg.tau)
        self.n_updates += 1
        zero = 0.0
        return {
            "loss/critic": float(loss_q.detach()),
            "loss/actor": zero,
            "loss/smoothing": zero,
            "loss/alpha": zero,
            "alpha": float(self.alpha),
            "entropy": zero,
            "q/mean": float(q1.detach().mean()),
        }

    # ---------------------------------------------------------------------------- state

    def state_dict(self) -> dict[str, Any]:
        """All that a resumed run needs: networks, targets, optimisers, temperature, RNG."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "generator": self.generator.get_state(),
            "act_generator": self.act_generator.get_state(),
            "n_updates": self.n_updates,
            "update_credit": self._update_credit,
            "prior": None if self.prior is None else self.prior.state_dict(),
        }

    def carry(self, state: dict[str, Any], parts: list[str]) -> None:
        """Take ``parts`` of another run's :meth:`state_dict` (same critic shape): critics (the
        twin Q, its targets and their Adam state) and/or temperature (log alpha and its Adam
        state). The actor, its optimiser, the update count and the RNGs stay this learner's."""
        if "critics" in parts:
            self.critic.load_state_dict(state["critic"])
            self.critic_target.load_state_dict(state["critic_target"])
            self.critic_opt.load_state_dict(
                stack_legacy_critic_opt_state(state["critic_opt"], self.critic.n_layers)
            )
        if "temperature" in parts:
            self.alpha_opt.load_state_dict(state["alpha_opt"])
            with torch.no_grad():
                self.log_alpha.copy_(state["log_alpha"])

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output (same architecture and config)."""
        self.actor.load_state_dict(state["actor"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.carry(state, ["critics", "temperature"])
        self.generator.set_state(state["generator"].cpu())
        self.act_generator.set_state(state["act_generator"].cpu())
        self.n_updates = int(state["n_updates"])
        self._update_credit = float(state["update_credit"])
        if self.prior is not None and state.get("prior") is not None:
            self.prior.load_state_dict(state["prior"])
