"""SAC's tanh-squashed Gaussian policy (sample, log-prob) and its losses: :func:`critic_loss`,
:func:`actor_loss` with the MELA :func:`smoothing_loss` (paper note S2, eq. 1) and
:func:`alpha_loss`."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

# --------------------------------------------------------------------------------------------
# The tanh-squashed Gaussian policy
# --------------------------------------------------------------------------------------------


def tanh_gaussian_log_prob(
    u: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor
) -> torch.Tensor:
    """log pi(a|s) of ``a = tanh(u)``, ``u ~ N(mean, exp(log_std)^2)``, summed over actions.

    Change of variables: ``log pi(a) = log N(u) - sum log(1 - tanh(u)^2)``, with the stable form
    ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))``. Shapes: (B, A) each -> (B,).
    """
    z = (u - mean) * torch.exp(-log_std)
    log_normal = -0.5 * z.pow(2) - log_std - 0.5 * math.log(2 * math.pi)
    log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
    return (log_normal - log_det).sum(-1)


def sample_action(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Reparameterised sample ``a = tanh(mean + std * eps)`` and its log-prob: (B, A), (B,)."""
    u = _pre_tanh_sample(mean, log_std, generator)
    return torch.tanh(u), tanh_gaussian_log_prob(u, mean, log_std)


def _pre_tanh_sample(
    mean: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator | None
) -> torch.Tensor:
    """``u = mean + exp(log_std) * eps``, ``eps ~ N(0, 1)`` drawn from ``generator``: (B, A)."""
    eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
    return mean + torch.exp(log_std) * eps


# --------------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------------


def critic_loss(q1: torch.Tensor, q2: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Soft Bellman residual of both Q networks: ``mse(q1, y) + mse(q2, y)``; (B,) -> scalar.

    ``y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(s')``.
    """
    return F.mse_loss(q1, target) + F.mse_loss(q2, target)


def smoothing_loss(
    mean_action: torch.Tensor,
    joint_pos: torch.Tensor,
    low: torch.Tensor,
    high: torch.Tensor,
) -> torch.Tensor:
    """Paper eq. 1: ``J = ||mu(s) - q||_2``, averaged over the batch.

    ``mean_action`` (B, A) is the deterministic action ``tanh(mean)`` in [-1, 1]; it is mapped to
    joint references (rad) by ``low + (a + 1) / 2 * (high - low)`` and compared with the measured
    joint positions ``joint_pos`` (B, A) (rad). Returns a scalar (rad).
    """
    reference = low + (mean_action + 1.0) * 0.5 * (high - low)
    return torch.linalg.vector_norm(reference - joint_pos, ord=2, dim=-1).mean()


def actor_loss(
    log_prob: torch.Tensor,
    q_min: torch.Tensor,
    alpha: torch.Tensor,
    smoothing: torch.Tensor,
    coef: float,
) -> torch.Tensor:
    """SAC policy loss ``E[alpha log pi(a|s) - min_j Q_j(s, a)]`` plus ``coef * J_smoothing``.

    The smoothing term (eq. 1) is back-propagated directly into the actor, not put in the reward.
    """
    return (alpha * log_prob - q_min).mean() + coef * smoothing


def alpha_loss(
    log_alpha: torch.Tensor, log_prob: torch.Tensor, target_entropy: float
) -> torch.Tensor:
    """Automatic temperature (note S2, eq. 2): ``-E[log_alpha (log pi(a|s) + H_target)]``."""
    return -(log_alpha * (log_prob.detach() + target_entropy)).mean()


def alpha_loss_grad(log_prob: torch.Tensor, target_entropy: float) -> torch.Tensor:
    """``d alpha_loss / d log_alpha = -E[log pi(a|s) + H_target]`` (a scalar), written out: the
    temperature step needs no autograd graph (saves a backward pass per update)."""
    return -(log_prob.detach() + target_entropy).mean()


def gate_prior_loss(gate: torch.Tensor, prior_gate: torch.Tensor) -> torch.Tensor:
    """mean_b KL(prior_gate_b || gate_b) = mean_b sum_n p_n log(p_n / g_n) (nats, >= 0) of two
    (B, N) gate batches: 0 where the gate routes each state as the prior (initial) gate did."""
    p = prior_gate.float()
    log_ratio = torch.log(p.clamp_min(1e-12)) - torch.log(gate.float().clamp_min(1e-12))
    return (p * log_ratio).sum(-1).mean()


def gate_balance_loss(gate: torch.Tensor) -> torch.Tensor:
    """KL(mean_b gate || uniform) = sum_n g_n log(N g_n) (nats, >= 0) of a (B, N) gate batch:
    0 when the experts are used equally over the batch, log N when one takes all of it."""
    g = gate.float().mean(0)
    return torch.sum(g * torch.log(g.clamp_min(1e-12) * g.shape[-1]))
