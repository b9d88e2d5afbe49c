"""A thin wrapper over MjModel/MjData with named accessors for the Jueying robot.

Everything the tasks and rewards need is read here by name (from the MJCF), so no other module
indexes qpos/qvel by number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from melacli.env import robot


@dataclass(frozen=True)
class RobotIndex:
    """Addresses into the compiled model, looked up once by name."""

    qpos_joints: np.ndarray  # (12,) qpos addresses of the joints
    qvel_joints: np.ndarray  # (12,) dof addresses
    root_qpos: int  # start of the free joint (7 entries: pos, quat wxyz)
    root_qvel: int  # start of the free joint dofs (6: lin world, ang body)
    trunk: int  # body id
    foot_geoms: np.ndarray  # (4,) geom ids, order LEGS
    robot_geom_mask: np.ndarray  # (ngeom,) bool, geoms of the robot
    foot_geom_mask: np.ndarray  # (ngeom,) bool
    actuators: np.ndarray  # (12,) actuator ids in JOINT_NAMES order

    @staticmethod
    def build(m: mujoco.MjModel) -> RobotIndex:
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot.JOINT_NAMES]
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "root")
        trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.TRUNK_BODY)
        feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in robot.FOOT_GEOMS]
        acts = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in robot.JOINT_NAMES]
        # a geom belongs to the robot if its body's root is the trunk
        robot_mask = m.body_rootid[m.geom_bodyid] == trunk
        foot_mask = np.zeros(m.ngeom, dtype=bool)
        foot_mask[feet] = True
        return RobotIndex(
            qpos_joints=m.jnt_qposadr[jid].copy(),
            qvel_joints=m.jnt_dofadr[jid].copy(),
            root_qpos=int(m.jnt_qposadr[root]),
            root_qvel=int(m.jnt_dofadr[root]),
            trunk=trunk,
            foot_geoms=np.array(feet),
            robot_geom_mask=robot_mask,
            foot_geom_mask=foot_mask,
            actuators=np.array(acts),
        )


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(4,) unit quaternion wxyz -> (3, 3) rotation matrix (body to world)."""
    mat = np.empty((3, 3))
    mujoco.mju_quat2Mat(mat.reshape(9), np.ascontiguousarray(q, dtype=np.float64))
    return mat


def yaw_of(q: np.ndarray) -> float:
    """Heading (rad) of the body x axis projected on the ground plane."""
    w, x, y, z = q.tolist() if isinstance(q, np.ndarray) else q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rot_z(yaw: float) -> np.ndarray:
    """(2, 2) planar rotation by ``yaw`` (rad)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


_BADQPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_BADQVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


class Physics:
    """MuJoCo model + data of one robot scene with named accessors (SI units)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData | None = None) -> None:
        self.model = model
        self.data = data if data is not None else mujoco.MjData(model)
        self.idx = RobotIndex.build(model)
        self._world_geom_mask = ~self.idx.robot_geom_mask
        # per geom: -1 world, 0..3 foot index, 4 other robot geom, 5 a trunk geom
        code = np.where(self.idx.robot_geom_mask, 4, -1)
        code[model.geom_bodyid == self.idx.trunk] = 5
        code[self.idx.foot_geoms] = np.arange(len(self.idx.foot_geoms))
        self._geom_code = code.tolist()
        self.robot_geoms: list[tuple[int, int, np.ndarray]] = [
            (int(g), int(model.geom_type[g]), model.geom_size[g].copy())
            for g in np.flatnonzero(self.idx.robot_geom_mask)
        ]
        """(geom id, mjtGeom type, (3,) size in m) of every robot geom (``poses``)."""

    # --- state ----------------------------------------------------------------------------
    def joint_pos(self) -> np.ndarray:
        """(12,) joint positions q (rad)."""
        return self.data.qpos[self.idx.qpos_joints].copy()

    def joint_vel(self) -> np.ndarray:
        """(12,) joint velocities (rad/s)."""
        return self.data.qvel[self.idx.qvel_joints].copy()

    def joint_torque(self) -> np.ndarray:
        """(12,) actuator torques after clamping (Nm)."""
        return self.data.actuator_force[self.idx.actuators].copy()

    def joint_reference(self) -> np.ndarray:
        """(12,) current interpolated PD references (actuator activations, rad)."""
        return self.data.act[self.idx.actuators].copy()

    def base_pos(self) -> np.ndarray:
        """(3,) trunk position in the world (m)."""
        a = self.idx.root_qpos
        return self.data.qpos[a : a + 3].copy()

    def base_quat(self) -> np.ndarray:
        """(4,) trunk orientation quaternion wxyz."""
        a = self.idx.root_qpos
        return self.data.qpos[a + 3 : a + 7].copy()

    def base_height(self) -> float:
        """Trunk height z in the world (m)."""
        return float(self.data.qpos[self.idx.root_qpos + 2])

    def base_lin_vel_world(self) -> np.ndarray:
        """(3,) trunk linear velocity in the world frame (m/s)."""
        a = self.idx.root_qvel
        return self.data.qvel[a : a + 3].copy()

    def base_ang_vel_body(self) -> np.ndarray:
        """(3,) trunk angular velocity in the body frame (rad/s), as a gyro measures."""
        a = self.idx.root_qvel
        return self.data.qvel[a + 3 : a + 6].copy()

    def yaw(self) -> float:
        """Heading of the trunk (rad)."""
        return yaw_of(self.base_quat())

    def yaw_rate_world(self) -> float:
        """Yaw angular velocity about the world z axis (rad/s)."""
        a = self.idx.root_qvel
        return float(quat_to_mat(self.base_quat())[2] @ self.data.qvel[a + 3 : a + 6])

    def gravity_in_body(self) -> np.ndarray:
        """(3,) unit gravity vector in the body frame; [0, 0, -1] when upright."""
        # R^T [0, 0, -1] is minus the last row of R
        return -quat_to_mat(self.base_quat())[2]

    def lin_vel_heading(self) -> np.ndarray:
        """(3,) base velocity in the heading frame: R_z(yaw)^T v_world (m/s)."""
        v = self.base_lin_vel_world()
        yaw = self.yaw()
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = float(v[0]), float(v[1])
        v[0] = c * vx + s * vy
        v[1] = -s * vx + c * vy
        return v

    def roll_pitch(self) -> tuple[float, float]:
        """Roll and pitch of the trunk (rad)."""
        w, x, y, z = self.base_quat()
        roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
        pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
        return float(roll), float(pitch)

    def tilt(self) -> float:
        """Angle between the body z axis and the world z axis (rad)."""
        # -gravity_in_body()[2] is R[2, 2]
        a = self.idx.root_qpos
        w, x, y, z = self.data.qpos[a + 3 : a + 7].tolist()
        r22 = w * w - x * x - y * y + z * z  # as mju_quat2Mat
        return math.acos(min(1.0, max(-1.0, r22)))

    def foot_pos(self) -> np.ndarray:
        """(4, 3) foot centres in the world (m), order LEGS."""
        return self.data.geom_xpos[self.idx.foot_geoms].copy()

    def foot_height(self) -> np.ndarray:
        """(4,) height of the foot soles above z=0 (m)."""
        r = self.model.geom_size[self.idx.foot_geoms, 0]
        return self.data.geom_xpos[self.idx.foot_geoms, 2] - r

    def foot_vel_world(self) -> np.ndarray:
        """(4, 2) horizontal foot velocities in the world (m/s)."""
        out = np.empty((4, 2))
        v6 = np.empty(6)
        for i, g in enumerate(self.idx.foot_geoms):
            mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_GEOM, g, v6, 0)
            out[i] = v6[3:5]
        return out

    # --- contacts ---------------------------------------------------------------------------
    def contacts(self) -> tuple[np.ndarray, bool]:
        """Foot contacts (4,) bool and whether any non-foot robot geom touches the world."""
        feet, body, _ = self.contacts_with_trunk()
        return feet, body

    def _world_contacts(self) -> list[tuple[int, int]]:
        """(contact index, robot geom code) of every robot-world contact; the code is 0..3 for a
        foot (order LEGS), 4 for another robot geom, 5 for a trunk geom."""
        code = self._geom_code
        out = []
        for i, (g1, g2) in enumerate(self.data.contact.geom[: self.data.ncon].tolist()):
            c1, c2 = code[g1], code[g2]
            if (c1 < 0) != (c2 < 0):  # not world-world or robot-robot
                out.append((i, c1 if c1 >= 0 else c2))
        return out

    def contacts_with_trunk(self) -> tuple[np.ndarray, bool, bool]:
        """Foot contacts (4,) bool, whether any non-foot robot geom touches the world, and
        whether a trunk geom does."""
        feet = np.zeros(4, dtype=bool)
        body = trunk = False
        for _, c in self._world_contacts():
            if c >= 4:
                body = True
                trunk = trunk or c == 5
            else:
                feet[c] = True
        return feet, body, trunk

    def foot_stumbles(self, cos_max: float) -> np.ndarray:
        """(4,) bool, order LEGS: the foot touches the world at a contact whose normal's vertical
        component is below ``cos_max`` in size (the normal more than arccos(cos_max) from
        vertical: the foot against a step's face or over its edge, not on a slope)."""
        out = np.zeros(4, dtype=bool)
        nz = self.data.contact.frame[:, 2]  # frame[:3] is the normal
        for i, c in self._world_contacts():
            if c < 4 and abs(nz[i]) < cos_max:
                out[c] = True
        return out

    def is_finite(self) -> bool:
        """False if the state has NaN/inf or exploded velocities (a diverged simulation)."""
        d = self.data
        # a NaN or inf anywhere makes the sum non-finite; one pass each instead of three
        if not math.isfinite(float(np.add.reduce(d.qpos))):
            return False
        vmax = float(np.max(np.abs(d.qvel), initial=0.0))
        return vmax < 1e3  # False for NaN too

    def instability_count(self) -> int:
        """How many times MuJoCo found a bad position, velocity or acceleration (NaN, inf or
        huge); it then resets the state to qpos0 inside mj_step, so a rise means divergence."""
        n = self.data.warning.number  # (mjNWARNING,) counters
        return int(n[_BADQPOS]) + int(n[_BADQVEL]) + int(n[_BADQACC])
