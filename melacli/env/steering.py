"""Steering towards the goal, shared by the per-env and the batch path.

Every function takes floats (one env, :class:`melacli.env.locomotion.LocomotionEnv`) or arrays
of shape (n,) (the batch path, :class:`melacli.env.batch.BatchStepper`) alike, so the two paths
compute the same numbers with the same code:

- :func:`bearing_error`: the trunk's yaw minus the bearing of the goal, and the squared distance;
- :func:`heading_turn`: the heading-holding reference trot's differential-stride turn
  (``env.gait.heading_gain``, ``heading_turn_max``);
- :func:`spin_steer`: the on-the-spot reference near the goal (``env.gait.spin_rate``);
- :func:`yaw_rate_target`: the yaw-velocity term's target (``env.yaw_rate_gain``);
- :func:`cap_goal`: the observed goal, no farther than ``env.goal_obs_max_m``.

Angles in rad (yaw about world z, counter-clockwise positive), distances in m.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

from melacli.env.config import GaitConfig

SPIN_MIN_DIST_M = 0.05
"""Within this distance (m) of the goal its bearing is ill-defined: no turn towards it."""

A = TypeVar("A", float, np.ndarray)


def wrap(angle: A) -> A:
    """``angle`` (rad) wrapped to [-pi, pi]."""
    return angle - (2 * math.pi) * np.round(angle / (2 * math.pi))


def cap_goal(gx: A, gy: A, max_m: float) -> tuple[A, A]:
    """The goal's offset (``gx``, ``gy``; m, any frame) scaled to at most ``max_m`` long, its
    direction kept (``env.goal_obs_max_m``); unchanged for ``max_m`` 0 or a nearer goal."""
    if max_m <= 0:
        return gx, gy
    scale = max_m / np.maximum(np.hypot(gx, gy), max_m)
    return gx * scale, gy * scale


def bearing_error(yaw: A, base_xy: np.ndarray, goal: np.ndarray) -> tuple[A, A]:
    """(the trunk's ``yaw`` minus the bearing of ``goal`` seen from ``base_xy``, wrapped (rad);
    the squared distance to the goal (m^2)). ``base_xy`` and ``goal``: (2,) or (n, 2)."""
    d = np.asarray(goal) - np.asarray(base_xy)
    dx, dy = d[..., 0], d[..., 1]
    return wrap(yaw - np.arctan2(dy, dx)), dx * dx + dy * dy


def heading_turn(error: A, gain: float, turn_max: float) -> A:
    """The reference trot's turn for a heading ``error`` (rad): ``clip(-gain * error,
    -turn_max, turn_max)`` (``ReferenceGait.joint_reference``'s ``turn``)."""
    return np.clip(-gain * error, -turn_max, turn_max)


def yaw_rate_target(error: A, dist2: A, gain: float, rate_max: float) -> A:
    """The yaw-velocity term's target (rad/s): ``clip(-gain * error, -rate_max, rate_max)``
    towards the goal, 0 within :data:`SPIN_MIN_DIST_M` of it."""
    return np.where(dist2 > SPIN_MIN_DIST_M**2, np.clip(-gain * error, -rate_max, rate_max), 0.0)


def spin_steer(
    error: A, dist2: A, goal_reached: float, gait: GaitConfig, turn: A
) -> tuple[A, A, A]:
    """(stride, turn, spin) of the reference trot (``ReferenceGait.joint_reference``'s
    arguments) with ``env.gait.spin_rate``: within ``goal_reached`` of the goal on the spot
    (stride ``spin_stride``), f = clip(-error / spin_deg, -1, 1), turn ``spin_turn * f`` and spin
    ``spin_rate * f`` (no turn within :data:`SPIN_MIN_DIST_M`); farther, a full stride turning
    by ``turn`` (:func:`heading_turn`) with no spin."""
    near = dist2 <= goal_reached**2
    f = np.clip(-error / math.radians(gait.spin_deg), -1.0, 1.0)
    f = np.where(dist2 > SPIN_MIN_DIST_M**2, f, 0.0)
    return (
        np.where(near, gait.spin_stride, 1.0),
        np.where(near, gait.spin_turn * f, turn),
        np.where(near, gait.spin_rate * f, 0.0),
    )
