"""Roll out a scripted or given action sequence in an environment and record it.

Scripts (actions in [-1, 1]^12 each policy step):

- ``stand``: hold the nominal stance;
- ``reference-gait``: replay the reference trot's joint references open loop;
- ``random``: uniform random actions (seeded);
- ``zero``: the middle of every joint's reference range;
- a ``.npy`` file of shape (T, 12).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from melacli.errors import MelaError

SCRIPTS = ("stand", "reference-gait", "random", "zero")


def load_actions(source: str, steps: int) -> np.ndarray | None:
    """Actions (T, 12) from a .npy file, or None for a named script."""
    if source in SCRIPTS:
        return None
    p = Path(source)
    if p.suffix != ".npy":
        raise MelaError(
            f"--actions: '{source}' is neither a script ({', '.join(SCRIPTS)}) nor .npy"
        )
    if not p.exists():
        raise MelaError(f"--actions: file '{source}' not found")
    try:
        a = np.load(p, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise MelaError(f"--actions: {source} is not a readable .npy array ({e})") from None
    if not isinstance(a, np.ndarray) or not np.issubdtype(a.dtype, np.number):
        raise MelaError(f"--actions: {source} does not hold a numeric (T, 12) array")
    if a.ndim != 2 or a.shape[1] != 12:
        raise MelaError(f"--actions: {source} has shape {a.shape}; expected (T, 12)")
    return np.clip(a.astype(np.float64), -1.0, 1.0)[:steps]


def scripted_action(env: Any, script: str, rng: np.random.Generator) -> np.ndarray:
    """The action of ``script`` for the env's current state."""
    from melacli.env.poses import NOMINAL

    if script == "stand":
        return env.action_map.to_action(NOMINAL.joints)
    if script == "reference-gait":
        return env.action_map.to_action(
            env.gait.joint_reference(env.phase + env.period / env.gait.period)
        )
    if script == "random":
        return rng.uniform(-1.0, 1.0, 12)
    return np.zeros(12)


def rollout(
    task: str,
    actions: str = "reference-gait",
    seconds: float = 5.0,
    seed: int = 0,
    pose: str | None = None,
    env_overrides: dict[str, Any] | None = None,
    render: bool = True,
    width: int = 320,
    height: int = 240,
) -> dict[str, Any]:
    """Run one episode; returns frames, rewards, the reward terms and summary figures."""
    from melacli.env.locomotion import LocomotionEnv

    steps = int(round(seconds * 25))
    given = load_actions(actions, steps)
    cfg = dict(env_overrides or {})
    cfg.setdefault("episode_s", seconds)
    env = LocomotionEnv(
        task, cfg, render_mode="rgb_array" if render else None, width=width, height=height
    )
    try:
        opts = {"pose": pose} if pose else {}
        obs, info = env.reset(seed=seed, options=opts)
        rng = np.random.default_rng(seed)
        frames, rewards, heights = [], [], []
        terms: dict[str, list[float]] = {}
        if render:
            frames.append(env.render())
        end = "time limit"
        for k in range(steps):
            if given is not None:
                if k >= len(given):
                    end = "end of action file"
                    break
                a = given[k]
            else:
                a = scripted_action(env, actions, rng)
            obs, r, term, trunc, info = env.step(a)
            rewards.append(r)
            heights.append(env.physics.base_height())
            for n, v in info["reward_terms"].items():
                terms.setdefault(n, []).append(v)
            if render:
                frames.append(env.render())
            if term or trunc:
                end = (
                    "diverged" if info.get("diverged") else ("terminated" if term else "time limit")
                )
                break
        return {
            "frames": frames,
            "fps": env.metadata["render_fps"],
            "rewards": np.array(rewards),
            "terms": {n: float(np.mean(v)) for n, v in terms.items()},
            "heights": np.array(heights),
            "pose": info.get("pose", env.init_pose),
            "end": end,
            "steps": len(rewards),
        }
    finally:
        env.close()
