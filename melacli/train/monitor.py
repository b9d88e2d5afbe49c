"""What the training loop measures along the way: deterministic evaluation episodes, the gate's
per-expert weights and entropy, and the randomisation draws of the envs that reset."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from melacli.env.locomotion import LocomotionEnv
from melacli.env.randomize import DRAW_NAMES
from melacli.eval.episodes import eval_options, run_episode
from melacli.train.metrics import MetricsWriter


def evaluate(
    actor: torch.nn.Module, task: str, env_cfg: Any, episodes: int, seed: int = 10_000
) -> dict[str, float]:
    """Deterministic episodes (fall recovery: one per pose) -> mean return, success, stand time."""
    env = LocomotionEnv(task, env_cfg)
    results = []
    with torch.no_grad():
        for k in range(episodes):

            def policy(obs: np.ndarray) -> np.ndarray:
                x = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
                return torch.tanh(actor(x)[0])[0].numpy().astype(np.float64)

            results.append(run_episode(env, policy, seed + k, eval_options(task, k)))
    env.close()
    stand = [r.stand_time for r in results if r.stand_time is not None]
    return {
        "eval/return": float(np.mean([r.ret for r in results])),
        "eval/step_reward": float(np.mean([r.ret / max(r.length, 1) for r in results])),
        "eval/success": float(np.mean([r.success for r in results])),
        "eval/length": float(np.mean([r.length for r in results])),
        "eval/stand_time": float(np.mean(stand)) if stand else float("nan"),
    }


def log_draws(log: MetricsWriter, samples: int, info: dict[str, Any]) -> None:
    """Append the randomisation draws of the envs that reset (``info["randomization"]``)."""
    for i, drawn in enumerate(info.get("randomization") or ()):
        if drawn is not None:
            log.write({"samples": samples, "env": i, **dict(zip(DRAW_NAMES, drawn))})


def gate_stats(actor: torch.nn.Module, obs: np.ndarray) -> dict[str, float]:
    """Per-expert mean gate weight and mean entropy on ``obs`` (B, 25); {} for an expert."""
    with torch.no_grad():
        out = actor(torch.as_tensor(obs, dtype=torch.float32))
    gate = out[2]
    if gate is None:
        return {}
    g = gate.float()
    ent = -(g * torch.log(g.clamp_min(1e-12))).sum(-1).mean()
    stats = {f"gate/w{n}": float(v) for n, v in enumerate(g.mean(0))}
    stats["gate/entropy"] = float(ent)
    stats["gate/entropy_max"] = float(np.log(g.shape[1]))
    stats["gate/top_share"] = float(g.max(-1).values.mean())
    return stats
