"""The policy to export: the torch source, its deterministic wrapper and the rollout
observations the parity check runs on."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from melacli.checkpoint import load_policy, resolve_policy_file
from melacli.env import robot
from melacli.export.formats import PARITY_MIN_OBS, Progress
from melacli.interface import policy_action_map, policy_goal_obs_max


@dataclass
class SourcePolicy:
    """A torch policy and what describes it: the policy file's blob and its path."""

    actor: nn.Module
    blob: dict[str, Any]
    policy_file: Path

    @property
    def arch(self) -> str:
        return str(self.actor.spec["arch"])

    @property
    def gated(self) -> bool:
        return self.arch != "expert"

    @property
    def task(self) -> str:
        meta, cfg = self.blob.get("meta", {}), self.blob.get("config", {})
        return str(meta.get("task") or cfg.get("env", {}).get("task") or "target-following")

    @property
    def env_config(self) -> dict[str, Any]:
        """The training env config, with keys older runs lack set to their old meaning, and the
        goal shown at most as far as the policy's observation record says (``goal_obs_max_m``,
        which a shipped policy may set after training)."""
        from melacli.env.config import upgrade_env_dict

        env = upgrade_env_dict(dict(self.blob.get("config", {}).get("env", {})))
        env["goal_obs_max_m"] = policy_goal_obs_max(self.blob)
        return env

    @property
    def action_map(self) -> Any:
        """The :class:`~melacli.env.control.ActionMap` the policy was trained with."""
        return policy_action_map(self.blob)


def load_source(run_or_policy: str | Path | SourcePolicy) -> SourcePolicy:
    """A run folder or ``policy.pt`` -> :class:`SourcePolicy` (actor in eval mode, on CPU)."""
    if isinstance(run_or_policy, SourcePolicy):
        return run_or_policy
    f = resolve_policy_file(run_or_policy)
    actor, blob = load_policy(f)
    return SourcePolicy(actor.cpu().eval(), blob, f)


class DeterministicPolicy(nn.Module):
    """``obs (B, 25) -> action = tanh(mean) (B, 12)`` and, with ``with_gate``, ``gate (B, N)``."""

    def __init__(self, actor: nn.Module, with_gate: bool = False) -> None:
        super().__init__()
        self.actor = actor
        self.with_gate = with_gate

    def forward(self, obs: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        out = self.actor(obs)
        action = torch.tanh(out.mean).clamp(-1.0, 1.0)  # ONNX's tanh can round past 1
        if self.with_gate:
            return action, out.gate
        return action


@torch.no_grad()
def torch_reference(actor: nn.Module, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Eager torch float32: ``obs (B, 25) -> (action (B, 12), gate (B, N) or None)``."""
    out = actor(torch.as_tensor(np.asarray(obs, np.float32)))
    gate = None if out.gate is None else out.gate.numpy()
    return torch.tanh(out.mean).numpy(), gate


# --------------------------------------------------------------------------- parity rollouts
@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block (restored after).

    Per-step batch-1 forwards are far slower with several threads on a loaded machine (measured
    on the shared 2-core box: 83 ms vs 0.7 ms for a paper-size MELA actor).
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def rollout_observations(
    source: SourcePolicy,
    n: int = PARITY_MIN_OBS,
    seed: int = 0,
    random_frac: float = 0.3,
    episode_s: float = 4.0,
    progress: Progress | None = None,
) -> np.ndarray:
    """(n, 25) float32 observations from seeded episodes of the policy in its task env.

    Each step takes a uniform random action with probability ``random_frac`` (else the policy's
    deterministic action), so short episodes still cover many states; episodes last
    ``episode_s`` seconds and are reset with seeds ``seed, seed + 1, ...``.
    """
    from melacli.env.locomotion import LocomotionEnv

    env_cfg = source.env_config | {"episode_s": episode_s}
    env = LocomotionEnv(source.task, env_cfg)
    rng = np.random.default_rng(seed)
    out = np.empty((n, env.observation_space.shape[0]), np.float32)
    try:
        with single_thread():
            _fill(env, source, out, seed, rng, random_frac, progress)
    finally:
        env.close()
    if progress is not None:
        progress("parity rollouts", n, n)
    return out


def _fill(
    env: Any,
    source: SourcePolicy,
    out: np.ndarray,
    seed: int,
    rng: np.random.Generator,
    random_frac: float,
    progress: Progress | None,
) -> None:
    """Write observations into ``out`` (n, 25) episode after episode."""
    n = len(out)
    k, ep = 0, 0
    while k < n:
        obs, _ = env.reset(seed=seed + ep)
        ep += 1
        while k < n:
            out[k] = obs
            k += 1
            if rng.random() < random_frac:
                act = rng.uniform(-1.0, 1.0, robot.ACTION_LOW.shape)
            else:
                act = torch_reference(source.actor, obs[None])[0][0].astype(np.float64)
            obs, _, term, trunc, info = env.step(act)
            if progress is not None and k % 100 == 0:
                progress("parity rollouts", k, n)
            if term or trunc or info.get("diverged"):
                break
