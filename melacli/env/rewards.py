"""The reward terms of table S3, one small function each, every one bounded in [0, 1].

phi(x, x_hat, alpha) = exp(alpha * ||x_hat - x||^2) (note S2, eq. 3) with the alphas of table S3.
The task reward is sum_k w_k r_k with the weights of table S4 (``EnvConfig.reward``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

# Widths of table S3.
ALPHA = {
    "base_pose": -2.35,
    "base_height": -51.16,
    "base_velocity": -18.42,
    "joint_torque": -0.003,
    "joint_velocity": -0.026,
    "yaw_velocity": -7.47,
    "joint_reference": -29.88,
    "heading": -2.35,
    "goal_position": -0.74,
    "foot_clearance": -460.50,
    "foot_placement": -18.42,
}

SLIP_ALPHA = ALPHA["base_velocity"]
"""The width of ``foot_slip`` (ours, not in table S3): base velocity's, so 0.2 m/s of slip
under one foot gives 0.48."""


_DOWN = np.array([0.0, 0.0, -1.0])
_FORWARD = np.array([1.0, 0.0, 0.0])


def phi(x: np.ndarray | float, x_hat: np.ndarray | float, alpha: float) -> float:
    """Radial basis reward exp(alpha * ||x_hat - x||^2) (alpha < 0)."""
    if type(x) is float and type(x_hat) is float:  # scalar terms: plain Python is ~10x faster
        d = x_hat - x
        return math.exp(alpha * (d * d))
    diff = np.subtract(x_hat, x, dtype=np.float64).ravel()
    return math.exp(alpha * float(np.dot(diff, diff)))


@dataclass
class RewardInputs:
    """Everything the reward terms read at one policy step (SI units, world frame unless said)."""

    gravity_body: np.ndarray  # (3,)
    base_height: float
    base_vel: np.ndarray  # (3,) world
    base_vel_target: np.ndarray  # (3,) world
    joint_torque: np.ndarray  # (12,) Nm
    joint_vel: np.ndarray  # (12,) rad/s
    joint_pos: np.ndarray  # (12,) rad
    foot_contacts: np.ndarray  # (4,) bool
    body_contact: bool
    yaw_rate: float  # rad/s, world z
    foot_height: np.ndarray  # (4,) m, soles above ground
    foot_vel: np.ndarray  # (4, 2) m/s, horizontal
    base_xy: np.ndarray  # (2,)
    foot_xy: np.ndarray  # (4, 2)
    target_height: float
    swing_height: float
    joint_pos_ref: np.ndarray | None = None  # (12,) reference gait
    contact_ref: np.ndarray | None = None  # (4,) bool
    goal_dir_body: np.ndarray | None = None  # (3,) unit vector base -> goal, body frame
    goal_xy: np.ndarray | None = None  # (2,)
    yaw_rate_target: float = 0.0  # rad/s, world z (``env.yaw_rate_gain``; the paper: 0)
    yaw_rate_alpha: float = ALPHA["yaw_velocity"]  # 1/(rad/s)^2 (``env.yaw_rate_alpha``)
    goal_position_radius: float = 0.0  # m (``env.goal_position_radius``; the paper: 0)
    foot_stumbles: np.ndarray | None = None  # (4,) bool, feet against a face (``env.stumble_deg``)
    goal_hold_error: np.ndarray | None = None  # (2,) m from the goal_hold anchor; None: not held


def base_pose(s: RewardInputs) -> float:
    return phi(s.gravity_body, _DOWN, ALPHA["base_pose"])


def base_height(s: RewardInputs) -> float:
    return phi(float(s.base_height), float(s.target_height), ALPHA["base_height"])


def base_velocity(s: RewardInputs) -> float:
    return phi(s.base_vel, s.base_vel_target, ALPHA["base_velocity"])


def joint_torque(s: RewardInputs) -> float:
    return phi(s.joint_torque, 0.0, ALPHA["joint_torque"])


def joint_velocity(s: RewardInputs) -> float:
    return phi(s.joint_vel, 0.0, ALPHA["joint_velocity"])


def foot_contact(s: RewardInputs) -> float:
    """Share of the four feet touching the ground (1 each foot in contact)."""
    return np.count_nonzero(s.foot_contacts) / s.foot_contacts.size


def body_contact(s: RewardInputs) -> float:
    """0 when any non-foot part of the robot touches the ground, else 1."""
    return 0.0 if s.body_contact else 1.0


def yaw_velocity(s: RewardInputs) -> float:
    """phi(yaw rate, desired yaw rate): 0 in the paper, towards the goal with
    ``env.yaw_rate_gain``; width ``env.yaw_rate_alpha`` (table S3's by default)."""
    return phi(float(s.yaw_rate), float(s.yaw_rate_target), float(s.yaw_rate_alpha))


def foot_clearance(s: RewardInputs) -> float:
    """Swing and stance: phi(1/4 sum_n (h_n - h_hat) v_n, 0): fast feet high, low feet still."""
    prod = (s.foot_height - s.swing_height)[:, None] * s.foot_vel
    return phi(np.add.reduce(prod, axis=0) / prod.shape[0], 0.0, ALPHA["foot_clearance"])


def joint_reference(s: RewardInputs) -> float:
    if s.joint_pos_ref is None:
        return 0.0
    return phi(s.joint_pos, s.joint_pos_ref, ALPHA["joint_reference"])


def contact_reference(s: RewardInputs) -> float:
    """Share of feet whose contact matches the reference gait's."""
    if s.contact_ref is None:
        return 0.0
    return np.count_nonzero(s.foot_contacts == s.contact_ref) / s.contact_ref.size


def foot_placement(s: RewardInputs) -> float:
    mean_xy = np.add.reduce(s.foot_xy, axis=0) / s.foot_xy.shape[0]
    return phi(mean_xy, s.base_xy, ALPHA["foot_placement"])


def heading(s: RewardInputs) -> float:
    if s.goal_dir_body is None:
        return 0.0
    return phi(s.goal_dir_body, _FORWARD, ALPHA["heading"])


def goal_position(s: RewardInputs) -> float:
    """phi of the distance to the goal beyond ``goal_position_radius`` (m), so 1 within it
    (table S3 with radius 0: the distance itself)."""
    if s.goal_xy is None:
        return 0.0
    if s.goal_position_radius <= 0:
        return phi(s.goal_xy, s.base_xy, ALPHA["goal_position"])
    d = math.hypot(float(s.goal_xy[0] - s.base_xy[0]), float(s.goal_xy[1] - s.base_xy[1]))
    return phi(max(d - s.goal_position_radius, 0.0), 0.0, ALPHA["goal_position"])


def goal_hold(s: RewardInputs) -> float:
    """phi(the trunk's displacement from where it first came within ``env.goal_reached`` of the
    goal, 0), relative to the goal (so it moves with a moving goal), with foot placement's width
    (0.1 m: 0.83); 1 while not held (``melacli.env.goals.update_hold``: never near yet, or the
    goal ran away). Turning on the spot at a near goal without walking onto it or off it (not
    in the paper)."""
    if s.goal_hold_error is None or math.isnan(float(s.goal_hold_error[0])):
        return 1.0
    return phi(s.goal_hold_error, 0.0, ALPHA["foot_placement"])


def foot_stumble(s: RewardInputs) -> float:
    """Share of the four feet not stumbling (1: none against a step's face or edge)."""
    if s.foot_stumbles is None:
        return 1.0
    return 1.0 - np.count_nonzero(s.foot_stumbles) / s.foot_stumbles.size


def foot_slip(s: RewardInputs) -> float:
    """phi(horizontal velocities of the feet touching the ground, 0): 1 when no foot in
    contact slides (not in the paper; IsaacLab's feet_slide)."""
    slide = s.foot_vel * s.foot_contacts[:, None]
    return phi(slide, 0.0, SLIP_ALPHA)


TERMS: dict[str, Callable[[RewardInputs], float]] = {
    "base_pose": base_pose,
    "base_height": base_height,
    "base_velocity": base_velocity,
    "joint_torque": joint_torque,
    "joint_velocity": joint_velocity,
    "foot_contact": foot_contact,
    "body_contact": body_contact,
    "yaw_velocity": yaw_velocity,
    "foot_clearance": foot_clearance,
    "joint_reference": joint_reference,
    "contact_reference": contact_reference,
    "foot_placement": foot_placement,
    "heading": heading,
    "goal_position": goal_position,
    "foot_stumble": foot_stumble,
    "foot_slip": foot_slip,
    "goal_hold": goal_hold,
}
"""Every reward term by name (the names of ``RewardWeights``)."""


def compute(s: RewardInputs, weights: dict[str, float]) -> tuple[float, dict[str, float]]:
    """Weighted reward and the unweighted value of every term with a non-zero weight."""
    terms = {name: TERMS[name](s) for name, w in weights.items() if w != 0.0}
    total = float(sum(weights[n] * v for n, v in terms.items()))
    return total, terms
