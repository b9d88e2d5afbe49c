"""A hand-engineered controller (fig. S2): a fixed-sequence stand-up and an open-loop trot.

It shows what learning adds. The stand-up is a timed keyframe sequence of joint references
(smoothstep interpolation): fold the legs, splay and "roll" the folded legs, bring the feet under
the body, push up through a crouch, stand. It uses no feedback inside the sequence, so it only
works from some poses: from prone, crouching, kneeling and the standing poses, not from the back
or the sides (that is the point of fig. S2). The trot replays the reference gait of
:class:`melacli.env.gait.ReferenceGait` open loop (no steering, no speed control).

State machine, at 25 Hz: at reset, if the trunk is upright (tilt < 30 deg, height >= 80 % of the
target) the robot trots (or stands, in tasks without a gait); otherwise it runs the stand-up.
While trotting, a tilt over 50 deg held for 0.5 s re-runs the stand-up (a fall detector, as
engineered controllers have).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from melacli.env.poses import NOMINAL
from melacli.eval.metrics import is_upright


def legs(hipx: float, hipy: float, knee: float, splay: bool = False) -> np.ndarray:
    """(12,) the same (hip roll, hip pitch, knee) on every leg (rad); ``splay`` mirrors the roll
    outward on the right legs."""
    sign = (1.0, -1.0, 1.0, -1.0) if splay else (1.0, 1.0, 1.0, 1.0)
    return np.array([v for s in sign for v in (hipx * s, hipy, knee)])


STANDUP_KEYFRAMES: tuple[tuple[float, str, np.ndarray], ...] = (
    (1.0, "fold", legs(0.0, -1.45, 2.75)),
    (2.0, "roll", legs(0.35, -1.45, 2.75, splay=True)),
    (3.0, "tuck", legs(0.0, -1.45, 2.75)),
    (4.0, "push up", legs(0.0, -1.3, 2.6)),
    (5.5, "rise", legs(0.0, -1.05, 2.1)),
    (7.0, "stand", NOMINAL.joints),
)
"""(time from the sequence start (s), name, joint references (12,) rad)."""

FALL_TILT_DEG = 50.0
FALL_HOLD_S = 0.5


def standup_reference(t: float, q_start: np.ndarray) -> np.ndarray:
    """Joint references (12,) rad at ``t`` s into the stand-up that started at ``q_start``."""
    times = [0.0] + [k[0] for k in STANDUP_KEYFRAMES]
    qs = [np.asarray(q_start, dtype=np.float64)] + [k[2] for k in STANDUP_KEYFRAMES]
    if t >= times[-1]:
        return qs[-1].copy()
    i = int(np.searchsorted(times, t, side="right")) - 1
    s = (t - times[i]) / (times[i + 1] - times[i])
    s = s * s * (3 - 2 * s)  # smoothstep
    return qs[i] + (qs[i + 1] - qs[i]) * s


class BaselineController:
    """The engineered controller as a policy: ``act(obs, env) -> (action (12,), None)``."""

    name = "baseline"
    n_experts = 0

    def __init__(self) -> None:
        self.mode = "trot"
        self.t_start = 0.0
        self.q_start = NOMINAL.joints.copy()
        self.trot = True
        self._tilted_since: float | None = None

    def reset(self, env: Any) -> None:
        """Choose the first mode from the state after ``env.reset``."""
        self.trot = bool(env.spec_task.uses_gait)
        self._tilted_since = None
        if self._upright(env):
            self.mode = "trot" if self.trot else "stand"
        else:
            self._start_standup(env)

    def _upright(self, env: Any) -> bool:
        p = env.physics
        return bool(is_upright(p.tilt(), p.base_height(), env.cfg.target_height))

    def _start_standup(self, env: Any) -> None:
        self.mode = "standup"
        self.t_start = float(env.t)
        self.q_start = env.physics.joint_pos()

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, None]:
        t = float(env.t)
        if self.mode == "standup":
            tau = t - self.t_start
            q = standup_reference(tau, self.q_start)
            if tau >= STANDUP_KEYFRAMES[-1][0]:
                self.mode = "trot" if self.trot else "stand"
            return env.action_map.to_action(q), None
        if self.mode == "trot":
            if env.physics.tilt() > math.radians(FALL_TILT_DEG):
                if self._tilted_since is None:
                    self._tilted_since = t
                elif t - self._tilted_since >= FALL_HOLD_S:
                    self._tilted_since = None
                    self._start_standup(env)
                    return self.act(obs, env)
            else:
                self._tilted_since = None
            q = env.gait.joint_reference(env.phase + env.period / env.gait.period)
            return env.action_map.to_action(q), None
        return env.action_map.to_action(NOMINAL.joints), None
