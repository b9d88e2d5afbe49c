"""The Jueying robot: MJCF names, joint table, action bounds and poses (no magic indices elsewhere).

Numbers come from the paper's table S2 and the first author's logged action bounds; see
``robots/jueying/README.md`` for every source and estimate.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from melacli.paths import robots_dir

LEGS = ("FL", "FR", "HL", "HR")
"""Front-left, front-right, hind-left, hind-right."""
JOINT_KINDS = ("HipX", "HipY", "Knee")
"""Hip roll, hip pitch, knee (maker's naming)."""
JOINT_NAMES = tuple(f"{leg}_{kind}" for leg in LEGS for kind in JOINT_KINDS)
"""The 12 joints in actuator / observation order."""
FOOT_GEOMS = tuple(f"{leg}_foot" for leg in LEGS)
TRUNK_BODY = "trunk"
IMU_SITE = "imu"

# Joint ranges of table S2 (deg -> rad), per kind.
JOINT_RANGE_DEG = {"HipX": (-25.0, 25.0), "HipY": (-159.0, 29.0), "Knee": (37.0, 164.0)}
# Per-joint action (reference) bounds from the authors' logs (rad).
ACTION_BOUNDS_BY_KIND = {
    "HipX": (-0.5236, 0.5236),
    "HipY": (-2.7925, 0.3491),
    "Knee": (0.6981, 2.7925),
}
# The nominal stance (rad): the centre of the default action box (melacli.env.control.ActionMap).
STANCE_BY_KIND = {"HipX": 0.0, "HipY": -0.8, "Knee": 1.6}
# Peak torques (Nm) and peak speeds (rad/s) of table S2.
PEAK_TORQUE = {"HipX": 75.0, "HipY": 75.0, "Knee": 110.0}
RATED_TORQUE = {"HipX": 25.0, "HipY": 25.0, "Knee": 45.0}  # continuous (table S2)
RATED_SPEED = {"HipX": 13.0, "HipY": 13.0, "Knee": 13.0}
PEAK_SPEED = {"HipX": 19.0, "HipY": 19.0, "Knee": 19.0}
KP = 700.0  # Nm/rad, table S6
KD = 10.0  # Nms/rad, table S6

TOTAL_MASS = 40.0  # kg
UPPER_LEG = 0.33  # m
LOWER_LEG = 0.34  # m
BODY_SIZE = (0.85, 0.30, 0.30)  # m, L x W x H
HIP_X_OFFSET = 0.33  # m, hips ahead of / behind the trunk centre (robots/jueying/jueying.xml)


def _per_joint(table: dict[str, tuple[float, float]] | dict[str, float]) -> np.ndarray:
    return np.array([table[k] for _ in LEGS for k in JOINT_KINDS], dtype=np.float64)


ACTION_LOW = _per_joint(ACTION_BOUNDS_BY_KIND)[:, 0]
"""(12,) lower reference bound per joint (rad)."""
ACTION_HIGH = _per_joint(ACTION_BOUNDS_BY_KIND)[:, 1]
"""(12,) upper reference bound per joint (rad)."""
STANCE = _per_joint(STANCE_BY_KIND)
"""(12,) nominal standing joint angles (rad)."""
TORQUE_LIMIT = _per_joint(PEAK_TORQUE)
"""(12,) peak torque per joint (Nm)."""
SPEED_LIMIT = _per_joint(RATED_SPEED)
"""(12,) reference speed limit per joint (rad/s)."""
RATED_TORQUE_PER_JOINT = _per_joint(RATED_TORQUE)
"""(12,) rated (continuous) torque per joint (Nm), table S2."""
PEAK_SPEED_PER_JOINT = _per_joint(PEAK_SPEED)
"""(12,) peak joint speed (rad/s), table S2: the no-load speed of ``melacli.env.motor``."""


def action_to_reference(action: np.ndarray) -> np.ndarray:
    """Map actions in [-1, 1]^12 to joint references (rad) under the ``joint-range`` mapping:
    low + (a + 1) / 2 * (high - low). An env's own mapping is ``env.action_map``."""
    return ACTION_LOW + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (ACTION_HIGH - ACTION_LOW)


def reference_to_action(q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`action_to_reference` (not clipped)."""
    return 2.0 * (q - ACTION_LOW) / (ACTION_HIGH - ACTION_LOW) - 1.0


def model_dir() -> Path:
    """``robots/jueying``."""
    return robots_dir() / "jueying"


def scene_path() -> Path:
    """The MJCF scene: robot plus floor, keyframes."""
    return model_dir() / "scene.xml"
