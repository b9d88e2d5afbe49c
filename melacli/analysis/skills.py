"""Motor-skill labels (paper Fig. 4A, table S1) from the robot's state, by a fixed rule.

The paper names eight fundamental motor skills but does not say how a state was assigned to one;
mela labels every policy step with the first rule below that holds (thresholds are the named
constants of this module, the two gravity ones shared with the gate fit from
:mod:`melacli.env.layout`; g is the unit gravity vector in the body frame, [0, 0, -1] upright):

====  =====================  ===================================================================
#     skill                  rule (first match wins)
====  =====================  ===================================================================
i     back_righting          g_z > UPSIDE_DOWN_GZ: the body's up axis points below the horizon
ii    lateral_rolling        |g_y| > LATERAL_GY: lying on a side (roll beyond about 45 deg)
iii   posture_control        tilt > POSTURE_TILT_DEG, or trunk height < POSTURE_HEIGHT_M
iv    standing_balance       horizontal speed < STAND_SPEED_M_S and |yaw rate| < TURN_RATE_RAD_S
v     turning_left           yaw rate > TURN_RATE_RAD_S (counter-clockwise seen from above)
vi    turning_right          yaw rate < -TURN_RATE_RAD_S
vii   small_step_trotting    forward speed < LARGE_STEP_SPEED_M_S
viii  large_step_trotting    otherwise
====  =====================  ===================================================================

Speeds are the base velocity in the heading frame (m/s); the yaw rate is about the world z axis,
``-g . omega_body`` (rad/s), and the rollouts' labels (:meth:`Traces.skills
<melacli.analysis.rollout.Traces.skills>`) take it averaged over one reference gait period
centred on the step (:func:`stride_mean`, ``TURN_WINDOW_S``): a trot's heading swings from
stride to stride, and per step half the steps of the shipped ``mela`` trotting straight on
``flat`` pass 0.3 rad/s (51 %; 0.4 % averaged), which labelled them turning. When the height is
unknown the height rule is skipped. The skills
group into the locomotion modes of fig. S12 (``MODES``): fall recovery (i-iii), standing (iv),
turning (v-vi) and trotting (vii-viii).
"""

from __future__ import annotations

import numpy as np

from melacli.env import layout
from melacli.env.layout import LATERAL_GY, UPSIDE_DOWN_GZ  # back righting, lateral rolling

SKILLS = (
    "back_righting",
    "lateral_rolling",
    "posture_control",
    "standing_balance",
    "turning_left",
    "turning_right",
    "small_step_trotting",
    "large_step_trotting",
)
"""The eight motor skills in the paper's order (i-viii); a label is an index into this."""
ROMAN = ("I", "II", "III", "IV", "V", "VI", "VII", "VIII")

POSTURE_TILT_DEG = 30.0
"""Tilt (deg) above this, not on the back or side -> posture control."""
POSTURE_HEIGHT_M = 0.384
"""Trunk height (m) below this -> posture control (80 % of the 0.48 m target height)."""
STAND_SPEED_M_S = 0.08
"""Horizontal speed (m/s) below this, and no turning -> standing balance."""
TURN_RATE_RAD_S = 0.3
"""|yaw rate| (rad/s) above this -> turning left / right."""
TURN_WINDOW_S = 0.6
"""The yaw rate of the turning rules is its mean over this window (s) centred on the step, one
period of the reference trot (``env.gait.period_s``), so the stride's own yaw swing is not a
turn."""
LARGE_STEP_SPEED_M_S = 0.2
"""Forward speed (m/s) at or above this -> large-step trotting, below -> small-step."""

MODES = ("fall_recovery", "standing", "turning", "trotting")
"""Locomotion modes (fig. S12 boundaries, Fig. 4D-E selections)."""
MODE_OF_SKILL = np.array([0, 0, 0, 1, 2, 2, 3, 3], dtype=np.int8)
"""Mode index of each skill index."""


def yaw_rate_world(gravity: np.ndarray, ang_vel_body: np.ndarray) -> np.ndarray:
    """(T,) yaw rate about the world z axis (rad/s): world z in the body frame is ``-g``."""
    return -np.einsum("ti,ti->t", np.asarray(gravity), np.asarray(ang_vel_body))


def label_skills(
    gravity: np.ndarray,
    lin_vel: np.ndarray,
    yaw_rate: np.ndarray,
    height: np.ndarray | None = None,
) -> np.ndarray:
    """(T,) int8 skill index per step by the module's rule.

    Args:
        gravity: (T, 3) unit gravity in the body frame.
        lin_vel: (T, 3) base velocity in the heading frame (m/s); x forward, y left.
        yaw_rate: (T,) world yaw rate (rad/s), positive = turning left.
        height: (T,) trunk height (m), or None / NaN entries when unknown.
    """
    g = np.atleast_2d(np.asarray(gravity, np.float64))
    v = np.atleast_2d(np.asarray(lin_vel, np.float64))
    w = np.asarray(yaw_rate, np.float64).reshape(-1)
    tilt = np.degrees(np.arccos(np.clip(-g[:, 2], -1.0, 1.0)))
    low = np.zeros(len(g), dtype=bool)
    if height is not None:
        h = np.asarray(height, np.float64).reshape(-1)
        low = np.nan_to_num(h, nan=np.inf) < POSTURE_HEIGHT_M
    speed = np.hypot(v[:, 0], v[:, 1])
    rules = [
        g[:, 2] > UPSIDE_DOWN_GZ,
        np.abs(g[:, 1]) > LATERAL_GY,
        (tilt > POSTURE_TILT_DEG) | low,
        (speed < STAND_SPEED_M_S) & (np.abs(w) < TURN_RATE_RAD_S),
        w > TURN_RATE_RAD_S,
        w < -TURN_RATE_RAD_S,
        v[:, 0] < LARGE_STEP_SPEED_M_S,
    ]
    return np.select(rules, np.arange(len(rules)), default=len(rules)).astype(np.int8)


def stride_mean(
    yaw_rate: np.ndarray, episode: np.ndarray, policy_hz: float, window_s: float = TURN_WINDOW_S
) -> np.ndarray:
    """(T,) the centred moving mean of ``yaw_rate`` (T,) over ``window_s`` (s; an odd number of
    policy steps at ``policy_hz``, at least 1), within each run of equal ``episode`` (T,): at an
    episode's ends the window is cut to the steps the episode has."""
    w = np.asarray(yaw_rate, np.float64).reshape(-1)
    ep = np.asarray(episode).reshape(-1)
    half = max(0, int(round(window_s * policy_hz)) // 2)
    out = np.empty_like(w)
    bounds = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1], True])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        c = np.r_[0.0, np.cumsum(w[a:b])]
        i = np.arange(b - a)
        lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, b - a)
        out[a:b] = (c[hi] - c[lo]) / (hi - lo)
    return out


def label_observations(obs: np.ndarray, height: np.ndarray | None = None) -> np.ndarray:
    """Skill labels from observations (T, 25) alone (fields a task masks read as 0)."""
    o = np.atleast_2d(np.asarray(obs, np.float64))
    F = layout.FIELDS
    g, w = o[:, F["gravity"]], o[:, F["ang_vel"]]
    return label_skills(g, o[:, F["lin_vel"]], yaw_rate_world(g, w), height)


def modes_of(skills: np.ndarray) -> np.ndarray:
    """(T,) mode index of each skill label."""
    return MODE_OF_SKILL[np.asarray(skills, np.int64)]


def segments(labels: np.ndarray, episode: np.ndarray | None = None) -> np.ndarray:
    """(K, 3) int rows ``(start, stop, label)`` of the runs of equal labels; a new episode
    always starts a new run."""
    lab = np.asarray(labels).reshape(-1)
    if lab.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    change = np.flatnonzero(lab[1:] != lab[:-1]) + 1
    if episode is not None:
        ep = np.asarray(episode).reshape(-1)
        change = np.union1d(change, np.flatnonzero(ep[1:] != ep[:-1]) + 1)
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [lab.size]])
    return np.stack([starts, stops, lab[starts]], axis=1).astype(np.int64)
