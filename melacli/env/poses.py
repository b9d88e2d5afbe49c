"""Initial poses: the nominal stance and the nine fall-recovery poses of fig. S26.

A pose is a trunk orientation (roll, pitch in rad) plus 12 joint angles; the trunk height is not
stored but computed so that the lowest point of the robot sits ``clearance`` above the floor
(no interpenetration at the first step). The same poses are written as keyframes in
``robots/jueying/scene.xml``; a test keeps both in step.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from melacli.env.physics import Physics, quat_to_mat


def _legs(hipx: float, hipy: float, knee: float, *, splay: bool = False) -> np.ndarray:
    """Same (hip roll, hip pitch, knee) on every leg; ``splay`` mirrors roll outward."""
    sign = np.array([1.0, -1.0, 1.0, -1.0]) if splay else np.ones(4)
    return np.stack([np.array([hipx * s, hipy, knee]) for s in sign]).reshape(12)


@dataclass(frozen=True)
class Pose:
    """A named initial configuration."""

    name: str
    roll: float  # rad
    pitch: float  # rad
    joints: np.ndarray  # (12,) rad
    description: str


FOLDED = (0.0, -1.45, 2.75)

NOMINAL = Pose("stand", 0.0, 0.0, _legs(0.0, -0.8, 1.6), "standing at nominal height")

FALL_POSES: tuple[Pose, ...] = (
    NOMINAL,
    Pose("stand-tall", 0.0, 0.0, _legs(0.0, -0.36, 0.72), "standing tall with straight knees"),
    Pose("sprawl", 0.0, 0.0, _legs(0.42, -0.35, 0.75, splay=True), "legs sprawled sideways"),
    Pose("supine", np.pi, 0.0, _legs(*FOLDED), "lying on the back"),
    Pose("left-side", -np.pi / 2, 0.0, _legs(0.0, -0.8, 1.6), "lying on the left side"),
    Pose("right-side", np.pi / 2, 0.0, _legs(0.0, -0.8, 1.6), "lying on the right side"),
    Pose("crouch", 0.0, 0.0, _legs(0.0, -1.3, 2.6), "crouching"),
    Pose(
        "kneel",
        0.0,
        0.0,
        np.concatenate([_legs(*FOLDED)[:6], _legs(0.0, -0.8, 1.6)[6:]]),
        "kneeling on the front legs",
    ),
    Pose("prone", 0.0, 0.0, _legs(*FOLDED), "lying on the abdomen"),
)
"""The nine fall-recovery initial poses of fig. S26, in the paper's order."""

POSES = {p.name: p for p in FALL_POSES}


def rpy_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(4,) quaternion wxyz of intrinsic z-y-x (yaw, pitch, roll) angles (rad)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


def lowest_point(physics: Physics) -> float:
    """Lowest z (m) over every robot geom, from the geoms' shapes (after mj_kinematics)."""
    m, d = physics.model, physics.data
    xpos, xmat = d.geom_xpos, d.geom_xmat
    low = np.inf
    for g, t, size in physics.robot_geoms:
        c2 = xpos[g, 2]
        if t == _SPHERE:
            z = c2 - size[0]
        elif t == _CAPSULE:
            z = c2 - abs(xmat[g, 8]) * size[1] - size[0]
        elif t == _CYLINDER:
            rz2 = xmat[g, 8]
            z = c2 - abs(rz2) * size[1] - size[0] * np.sqrt(max(0.0, 1 - rz2**2))
        elif t == _BOX:
            z = c2 - float(np.abs(xmat[g, 6:9]) @ size)  # z row: world z of each local axis
        else:
            z = c2 - m.geom_rbound[g]
        low = min(low, z)
    return float(low)


_SPHERE = int(mujoco.mjtGeom.mjGEOM_SPHERE)
_CAPSULE = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
_CYLINDER = int(mujoco.mjtGeom.mjGEOM_CYLINDER)
_BOX = int(mujoco.mjtGeom.mjGEOM_BOX)


def place(
    physics: Physics,
    joints: np.ndarray,
    roll: float,
    pitch: float,
    yaw: float = 0.0,
    xy: tuple[float, float] = (0.0, 0.0),
    clearance: float = 0.002,
    ground: float = 0.0,
) -> None:
    """Set the robot to a pose with zero velocity, lowest point ``clearance`` above ``ground``.

    Also sets the PD references (actuator activations) to the joint angles clipped to their
    bounds, so the servo starts at rest.
    """
    m, d = physics.model, physics.data
    a = physics.idx.root_qpos
    d.qvel[:] = 0.0
    d.qpos[a : a + 3] = [xy[0], xy[1], 2.0]
    d.qpos[a + 3 : a + 7] = rpy_to_quat(roll, pitch, yaw)
    d.qpos[physics.idx.qpos_joints] = joints
    mujoco.mj_kinematics(m, d)
    d.qpos[a + 2] += ground + clearance - lowest_point(physics)
    lo, hi = m.actuator_actrange[physics.idx.actuators].T
    d.act[physics.idx.actuators] = np.clip(joints, lo, hi)
    mujoco.mj_forward(m, d)


def body_up_axis(physics: Physics) -> np.ndarray:
    """(3,) the body z axis in the world."""
    return quat_to_mat(physics.base_quat())[:, 2]
