"""The table S3 reward terms over a batch of robots: one function per term, each the numpy
counterpart of the function of the same name in :mod:`melacli.env.rewards` (the reference).

Every input is stacked along a leading batch axis of ``n`` robots; every term returns (n,)
float64 in [0, 1]. The same operations run in the same order as the per-robot reference; the
transcendental functions are numpy's (``np.exp``), which can differ from ``math.exp`` in the
last bit, so a term matches the reference to about 1e-16 (tested to 1e-9 in
``tests/test_batch.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from melacli.env.rewards import ALPHA, SLIP_ALPHA

_DOWN = np.array([0.0, 0.0, -1.0])
_FORWARD = np.array([1.0, 0.0, 0.0])


def phi(x: np.ndarray, x_hat: np.ndarray | float, alpha: float) -> np.ndarray:
    """Radial basis reward exp(alpha * ||x_hat - x||^2) per row: ``x`` (n, ...) or (n,)."""
    diff = np.subtract(x_hat, x, dtype=np.float64)
    if diff.ndim == 1:
        sq = diff * diff
    else:
        sq = np.einsum("ij,ij->i", diff.reshape(diff.shape[0], -1), diff.reshape(diff.shape[0], -1))
    return np.exp(alpha * sq)


@dataclass
class BatchRewardInputs:
    """What the terms read at one policy step, for ``n`` robots (SI units, world frame unless
    said). Inputs of zero-weight terms may be left ``None``."""

    gravity_body: np.ndarray  # (n, 3)
    base_height: np.ndarray  # (n,) m
    base_vel: np.ndarray  # (n, 3) m/s, world
    base_vel_target: np.ndarray | None  # (n, 3) m/s, world
    joint_torque: np.ndarray  # (n, 12) Nm
    joint_vel: np.ndarray  # (n, 12) rad/s
    joint_pos: np.ndarray  # (n, 12) rad
    foot_contacts: np.ndarray  # (n, 4) bool
    body_contact: np.ndarray  # (n,) bool
    target_height: float  # m
    swing_height: float  # m
    base_xy: np.ndarray  # (n, 2) m
    yaw_rate: np.ndarray | None = None  # (n,) rad/s, world z
    foot_height: np.ndarray | None = None  # (n, 4) m, soles above ground
    foot_vel: np.ndarray | None = None  # (n, 4, 2) m/s, horizontal
    foot_xy: np.ndarray | None = None  # (n, 4, 2) m
    joint_pos_ref: np.ndarray | None = None  # (n, 12) rad, reference gait
    contact_ref: np.ndarray | None = None  # (n, 4) bool, reference gait
    goal_dir_body: np.ndarray | None = None  # (n, 3) unit vector base -> goal, body frame
    goal_xy: np.ndarray | None = None  # (n, 2) m
    yaw_rate_target: np.ndarray | None = None  # (n,) rad/s; None: 0 (the paper)
    yaw_rate_alpha: float = ALPHA["yaw_velocity"]  # 1/(rad/s)^2 (``env.yaw_rate_alpha``)
    goal_position_radius: float = 0.0  # m (``env.goal_position_radius``; the paper: 0)
    foot_stumbles: np.ndarray | None = None  # (n, 4) bool, feet against a face
    goal_hold_error: np.ndarray | None = None  # (n, 2) m from the goal_hold anchor, NaN: not held


def _need(x: np.ndarray | None, name: str) -> np.ndarray:
    if x is None:
        raise ValueError(f"batch reward: input {name} was not computed")
    return x


def base_pose(s: BatchRewardInputs) -> np.ndarray:
    return phi(s.gravity_body, _DOWN, ALPHA["base_pose"])


def base_height(s: BatchRewardInputs) -> np.ndarray:
    return phi(s.base_height, s.target_height, ALPHA["base_height"])


def base_velocity(s: BatchRewardInputs) -> np.ndarray:
    return phi(s.base_vel, _need(s.base_vel_target, "base_vel_target"), ALPHA["base_velocity"])


def joint_torque(s: BatchRewardInputs) -> np.ndarray:
    return phi(s.joint_torque, 0.0, ALPHA["joint_torque"])


def joint_velocity(s: BatchRewardInputs) -> np.ndarray:
    return phi(s.joint_vel, 0.0, ALPHA["joint_velocity"])


def foot_contact(s: BatchRewardInputs) -> np.ndarray:
    """Share of the four feet touching the ground."""
    return np.count_nonzero(s.foot_contacts, axis=1) / s.foot_contacts.shape[1]


def body_contact(s: BatchRewardInputs) -> np.ndarray:
    """0 where any non-foot part of the robot touches the ground, else 1."""
    return np.where(s.body_contact, 0.0, 1.0)


def yaw_velocity(s: BatchRewardInputs) -> np.ndarray:
    target = 0.0 if s.yaw_rate_target is None else s.yaw_rate_target
    return phi(_need(s.yaw_rate, "yaw_rate"), target, s.yaw_rate_alpha)


def foot_clearance(s: BatchRewardInputs) -> np.ndarray:
    """Swing and stance: phi(1/4 sum_n (h_n - h_hat) v_n, 0)."""
    h = _need(s.foot_height, "foot_height")
    prod = (h - s.swing_height)[:, :, None] * _need(s.foot_vel, "foot_vel")
    return phi(np.add.reduce(prod, axis=1) / prod.shape[1], 0.0, ALPHA["foot_clearance"])


def joint_reference(s: BatchRewardInputs) -> np.ndarray:
    ref = _need(s.joint_pos_ref, "joint_pos_ref")
    return phi(s.joint_pos, ref, ALPHA["joint_reference"])


def contact_reference(s: BatchRewardInputs) -> np.ndarray:
    """Share of feet whose contact matches the reference gait's."""
    ref = _need(s.contact_ref, "contact_ref")
    return np.count_nonzero(s.foot_contacts == ref, axis=1) / ref.shape[1]


def foot_placement(s: BatchRewardInputs) -> np.ndarray:
    xy = _need(s.foot_xy, "foot_xy")
    mean_xy = np.add.reduce(xy, axis=1) / xy.shape[1]
    return phi(mean_xy, s.base_xy, ALPHA["foot_placement"])


def heading(s: BatchRewardInputs) -> np.ndarray:
    return phi(_need(s.goal_dir_body, "goal_dir_body"), _FORWARD, ALPHA["heading"])


def goal_position(s: BatchRewardInputs) -> np.ndarray:
    """phi of the distance to the goal beyond ``goal_position_radius`` (m), per row."""
    goal = _need(s.goal_xy, "goal_xy")
    if s.goal_position_radius <= 0:
        return phi(goal, s.base_xy, ALPHA["goal_position"])
    d = np.linalg.norm(goal - s.base_xy, axis=-1)
    return phi(np.maximum(d - s.goal_position_radius, 0.0), 0.0, ALPHA["goal_position"])


def goal_hold(s: BatchRewardInputs) -> np.ndarray:
    """phi(displacement from the goal_hold anchor, 0) per row; 1 where not held."""
    if s.goal_hold_error is None:
        return np.ones(s.base_height.shape[0])
    err = s.goal_hold_error
    free = np.isnan(err[:, 0])
    return np.where(free, 1.0, phi(np.where(free[:, None], 0.0, err), 0.0, ALPHA["foot_placement"]))


def foot_stumble(s: BatchRewardInputs) -> np.ndarray:
    """Share of the four feet not stumbling."""
    st = _need(s.foot_stumbles, "foot_stumbles")
    return 1.0 - np.count_nonzero(st, axis=1) / st.shape[1]


def foot_slip(s: BatchRewardInputs) -> np.ndarray:
    """phi(horizontal velocities of the feet touching the ground, 0)."""
    slide = _need(s.foot_vel, "foot_vel") * s.foot_contacts[:, :, None]
    return phi(slide, 0.0, SLIP_ALPHA)


TERMS: dict[str, Callable[[BatchRewardInputs], np.ndarray]] = {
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
"""Every batched term by name (the names of ``melacli.env.rewards.TERMS``)."""


def compute(
    s: BatchRewardInputs, weights: dict[str, float]
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Weighted reward (n,) and the unweighted (n,) value of every term with a non-zero weight,
    summed in the order of ``weights`` as :func:`melacli.env.rewards.compute` does."""
    terms = {name: TERMS[name](s) for name, w in weights.items() if w != 0.0}
    total = np.zeros(s.base_height.shape[0])
    for name, v in terms.items():
        total = total + weights[name] * v
    return total, terms
