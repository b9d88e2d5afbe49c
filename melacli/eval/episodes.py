"""Run one seeded episode with a policy and judge the task's success.

Success rules (also in ``TaskSpec.success``):

- fall-recovery: stood up - for the last second the tilt stays under 30 deg and the trunk above
  80 % of the target height;
- trotting: no termination and mean forward speed (heading frame) at least half the reference;
- target-following: the episode ends upright within 0.5 m of the goal.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from melacli.env.locomotion import LocomotionEnv
from melacli.eval.metrics import is_upright

Policy = Callable[[np.ndarray], np.ndarray]
"""Maps an observation (25,) to an action (12,) in [-1, 1]."""


@dataclass
class EpisodeResult:
    """Summary of one episode."""

    ret: float
    length: int
    success: bool
    init_pose: str
    terminated: bool
    diverged: bool
    final_height: float
    stand_time: float | None  # s until first upright-and-high (fall recovery), None if never
    terms: dict[str, float] = field(default_factory=dict)


def upright(tilt: np.ndarray, height: np.ndarray, target: float) -> np.ndarray:
    """Per-step bool: :func:`melacli.eval.metrics.is_upright` (tilt < 30 deg, height >= 80 %)."""
    return is_upright(tilt, height, target)


def judge(
    env: LocomotionEnv, tilt: np.ndarray, height: np.ndarray, fwd: np.ndarray, term: bool
) -> bool:
    """The task's success rule on an episode's traces (per policy step)."""
    task = env.spec_task.name
    if len(height) == 0:
        return False
    if task == "fall-recovery":
        last = max(1, int(round(env.cfg.policy_hz)))
        return bool(upright(tilt[-last:], height[-last:], env.cfg.target_height).all())
    if task == "trotting":
        return (not term) and float(np.mean(fwd)) >= 0.5 * env.cfg.gait.forward_speed
    dist = float(np.linalg.norm(env.goal - env.physics.base_pos()[:2]))
    return bool(dist <= 0.5 and upright(tilt[-1:], height[-1:], env.cfg.target_height).all())


def run_episode(
    env: LocomotionEnv, policy: Policy, seed: int, options: dict | None = None
) -> EpisodeResult:
    """Play one episode from ``env.reset(seed=seed, options=options)`` until it ends."""
    obs, info = env.reset(seed=seed, options=options)
    ret, n = 0.0, 0
    tilt, height, fwd = [], [], []
    terms: dict[str, float] = {}
    term = diverged = False
    while True:
        obs, r, term, trunc, info = env.step(policy(obs))
        ret += r
        n += 1
        diverged = bool(info.get("diverged", False))
        if diverged:
            break
        tilt.append(env.physics.tilt())
        height.append(env.physics.base_height())
        fwd.append(env.physics.lin_vel_heading()[0])
        for k, v in info["reward_terms"].items():
            terms[k] = terms.get(k, 0.0) + v
        if term or trunc:
            break
    t_arr, h_arr = np.array(tilt), np.array(height)
    up = upright(t_arr, h_arr, env.cfg.target_height) if len(h_arr) else np.zeros(0, bool)
    stand = float((np.argmax(up) + 1) / env.cfg.policy_hz) if up.any() else None
    return EpisodeResult(
        ret=ret,
        length=n,
        success=False if diverged else judge(env, t_arr, h_arr, np.array(fwd), term),
        init_pose=env.init_pose,
        terminated=bool(term),
        diverged=diverged,
        final_height=float(h_arr[-1]) if len(h_arr) else float("nan"),
        stand_time=stand,
        terms={k: v / max(n, 1) for k, v in terms.items()},
    )


def eval_options(task: str, episode: int) -> dict:
    """Reset options of evaluation episode ``episode``: fall recovery cycles the nine poses."""
    from melacli.env.poses import FALL_POSES

    if task == "fall-recovery":
        return {"pose": FALL_POSES[episode % len(FALL_POSES)].name}
    if task == "trotting":
        return {"pose": "gait"}
    return {}
