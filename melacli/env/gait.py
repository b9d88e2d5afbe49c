"""A reference diagonal trot (period 0.6 s) built from foot trajectories and leg inverse kinematics.

The paper imitated the maker's trotting gait, which is not public. This one is a textbook trot:
diagonal pairs (FL, HR) and (FR, HL) half a period apart, duty factor 0.5; in stance the foot
slides back under the hip at the reference speed, in swing it returns along a cosine profile and
lifts by ``swing_height`` (a half sine). Joint references come from planar two-link inverse
kinematics with the hip roll at 0.

Leg kinematics (axes (0, -1, 0), knees pointing back, as the paper's table S2 convention):
foot x = L1 sin(q1) + L2 sin(q1 + q2), foot z = -L1 cos(q1) - L2 cos(q1 + q2), relative to the hip
pitch axis, with q1 the hip pitch and q2 the knee.
"""

from __future__ import annotations

import math

import numpy as np

from melacli.env import robot
from melacli.env.config import GaitConfig

PAIR_OFFSET = np.array([0.0, 0.5, 0.5, 0.0])
"""Phase offset of each leg (FL, FR, HL, HR): the diagonal pairs move together."""
LEFT_LEGS = (0, 2)
"""Indices of the left legs (FL, HL) in leg order."""
HIP_X = (robot.HIP_X_OFFSET, robot.HIP_X_OFFSET, -robot.HIP_X_OFFSET, -robot.HIP_X_OFFSET)
"""Fore-aft position of each leg's hip relative to the trunk centre (m), leg order."""


def leg_fk(q1: np.ndarray, q2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foot (x, z) relative to the hip pitch axis (m) for hip pitch ``q1`` and knee ``q2`` (rad)."""
    l1, l2 = robot.UPPER_LEG, robot.LOWER_LEG
    x = l1 * np.sin(q1) + l2 * np.sin(q1 + q2)
    z = -l1 * np.cos(q1) - l2 * np.cos(q1 + q2)
    return x, z


def leg_ik(x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Hip pitch and knee (rad, knee > 0) that put the foot at (x, z) (m); unreachable targets
    are clipped to the workspace."""
    l1, l2 = robot.UPPER_LEG, robot.LOWER_LEG
    d2 = x * x + z * z
    c2 = np.clip((d2 - l1 * l1 - l2 * l2) / (2 * l1 * l2), -1.0, 1.0)
    q2 = np.arccos(c2)
    q1 = np.arctan2(x, -z) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return q1, q2


class ReferenceGait:
    """Joint references and contact references of the reference trot as functions of phase."""

    def __init__(self, cfg: GaitConfig) -> None:
        self.cfg = cfg
        self.period = cfg.period_s
        # m per stance: the feet sweep at stride_gain * forward_speed (slip and PD lag lose
        # the rest; see GaitConfig.stride_gain)
        self.step_length = cfg.stride_gain * cfg.forward_speed * cfg.period_s * 0.5
        x0, z0 = leg_fk(np.array(cfg.hip_pitch), np.array(cfg.knee))
        self.x0, self.z0 = float(x0), float(z0)
        self._pairs = [
            (float(off), np.flatnonzero(PAIR_OFFSET == off).tolist())
            for off in np.unique(PAIR_OFFSET)
        ]

    def leg_phase(self, phase: float) -> np.ndarray:
        """(4,) phase of each leg in [0, 1); stance on [0, 0.5), swing on [0.5, 1)."""
        return np.mod(phase + PAIR_OFFSET, 1.0)

    def foot_targets(self, phase: float) -> tuple[np.ndarray, np.ndarray]:
        """Foot (x, z) of the four legs relative to their hips (m), each (4,)."""
        p = self.leg_phase(phase)
        half = self.step_length / 2
        stance = p < 0.5
        s = np.where(stance, p / 0.5, (p - 0.5) / 0.5)
        x = np.where(stance, half - 2 * half * s, -half + 2 * half * (1 - np.cos(np.pi * s)) / 2)
        z = np.where(stance, 0.0, self.cfg.swing_height * np.sin(np.pi * s))
        return self.x0 + x, self.z0 + z

    def joint_reference(
        self, phase: float, turn: float = 0.0, spin: float = 0.0, stride: float = 1.0
    ) -> np.ndarray:
        """(12,) joint references (rad) at ``phase`` in [0, 1).

        ``turn`` steers by differential stride: the left legs' step length is scaled by
        ``stride - turn`` and the right legs' by ``stride + turn`` (> 0 turns left; with
        ``stride`` 1, above 1 the left feet step backwards; ``stride`` 0 trots on the spot, the
        left and right feet stepping in opposite directions). Replayed open loop with the
        default gait: turn 0.5, 1.0, 1.5 gave +0.24, +0.47, +0.77 rad/s at 0.25, 0.12, 0.08 m/s
        (3 episodes each, no falls); beyond that it saturates and falls (turn 2.0: 0.68 rad/s;
        2.5: 3 falls in 3).

        ``spin`` (rad/s, > 0 left) steers by lateral steps: in stance each foot sweeps sideways
        by the arc the trunk turns through above it (``spin * stance time * hip x``; front feet
        to the right and hind feet to the left for a left turn) and swings back, through the
        hip roll (:meth:`_leg_reference_3d`). Replayed open loop with the default gait at
        0.45 m/s, ``stride`` 0, ``turn`` 0.5 and ``spin`` 1.0 turn at 1.36-1.56 rad/s moving
        0.03 m/s (2 episodes of 4 s, no falls); ``spin`` 1.0 alone: 0.96-1.01 rad/s.
        """
        if turn or spin or stride != 1.0:
            return self._turning_reference(phase, turn, spin, stride)
        # Legs with the same PAIR_OFFSET share a phase, so two scalar IK solves in plain
        # Python serve the four legs (the formulas of foot_targets and leg_ik).
        out = np.zeros(12)
        for off, legs in self._pairs:
            q1, q2 = self._leg_reference((phase + off) % 1.0)
            for leg in legs:
                out[3 * leg + 1] = q1
                out[3 * leg + 2] = q2
        return out

    def _turning_reference(
        self, phase: float, turn: float, spin: float = 0.0, stride: float = 1.0
    ) -> np.ndarray:
        out = np.zeros(12)
        stance_s = 0.5 * self.period
        for leg, off in enumerate(PAIR_OFFSET):
            scale = stride - turn if leg in LEFT_LEGS else stride + turn
            p = (phase + float(off)) % 1.0
            if spin:
                # the sideways sweep of a foot under a trunk turning at `spin` during stance
                sweep = self.cfg.stride_gain * spin * stance_s * HIP_X[leg]
                q0, q1, q2 = self._leg_reference_3d(p, scale, sweep)
                out[3 * leg] = q0
            else:
                q1, q2 = self._leg_reference(p, scale)
            out[3 * leg + 1] = q1
            out[3 * leg + 2] = q2
        return out

    def _leg_reference_3d(self, p: float, scale: float, sweep: float) -> tuple[float, float, float]:
        """Hip roll, hip pitch and knee (rad) of a leg at leg phase ``p`` whose step length is
        scaled by ``scale`` and whose foot sweeps ``sweep`` m sideways in stance (from
        +sweep/2 to -sweep/2, back along a cosine in swing). The hip roll tilts the leg's
        plane to reach the lateral offset; the pitch and knee solve the planar problem in that
        plane (the small lateral offset of the pitch axis from the roll axis is ignored)."""
        half = sweep / 2
        if p < 0.5:
            y = half - 2 * half * (p / 0.5)
        else:
            y = -half + 2 * half * (1 - math.cos(math.pi * (p - 0.5) / 0.5)) / 2
        x, z = self._foot_xz(p, scale)
        q0 = math.atan2(y, -z)  # roll about +x moves a hanging foot to +y
        q1, q2 = self._planar_ik(x, -math.hypot(y, z))
        return q0, q1, q2

    def _leg_reference(self, p: float, scale: float = 1.0) -> tuple[float, float]:
        """Hip pitch and knee (rad) of a leg at leg phase ``p`` in [0, 1), its step length
        scaled by ``scale``."""
        x, z = self._foot_xz(p, scale)
        return self._planar_ik(x, z)

    def _foot_xz(self, p: float, scale: float) -> tuple[float, float]:
        """Foot (x, z) relative to the hip pitch axis (m) at leg phase ``p``, step length scaled
        by ``scale`` (the scalar form of :meth:`foot_targets`)."""
        half = self.step_length * scale / 2
        if p < 0.5:
            s = p / 0.5
            x = half - 2 * half * s
            z = 0.0
        else:
            s = (p - 0.5) / 0.5
            x = -half + 2 * half * (1 - math.cos(math.pi * s)) / 2
            z = self.cfg.swing_height * math.sin(math.pi * s)
        return x + self.x0, z + self.z0

    @staticmethod
    def _planar_ik(x: float, z: float) -> tuple[float, float]:
        """The scalar form of :func:`leg_ik`: hip pitch and knee (rad) for the foot at (x, z)."""
        l1, l2 = robot.UPPER_LEG, robot.LOWER_LEG
        c2 = min(1.0, max(-1.0, (x * x + z * z - l1 * l1 - l2 * l2) / (2 * l1 * l2)))
        q2 = math.acos(c2)
        q1 = math.atan2(x, -z) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
        return q1, q2

    def joint_references(
        self,
        phases: np.ndarray,
        turns: np.ndarray | None = None,
        spins: np.ndarray | None = None,
        strides: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, 12) joint references (rad) at ``phases`` (n,) in [0, 1): :meth:`joint_reference`
        over a batch, by the same formulas in numpy. ``turns``, ``spins``, ``strides`` (n,):
        each row's differential stride, sideways-step turn rate (rad/s) and forward stride
        scale; None: 0, 0 and 1 (all None: the straight trot)."""
        phases = np.asarray(phases, dtype=np.float64)
        n = phases.shape[0]
        if turns is None and spins is None and strides is None:
            offsets = np.array([off for off, _ in self._pairs])
            q1, q2 = self._leg_references((phases[:, None] + offsets) % 1.0)  # (n, pairs)
            out = np.zeros((n, 12))
            for k, (_, legs) in enumerate(self._pairs):
                for leg in legs:
                    out[:, 3 * leg + 1] = q1[:, k]
                    out[:, 3 * leg + 2] = q2[:, k]
            return out
        turn = np.zeros((n, 1)) if turns is None else np.asarray(turns, np.float64)[:, None]
        base = np.ones((n, 1)) if strides is None else np.asarray(strides, np.float64)[:, None]
        left = np.isin(np.arange(4), LEFT_LEGS)[None, :]
        scale = np.where(left, base - turn, base + turn)  # (n, 4)
        p = (phases[:, None] + PAIR_OFFSET[None, :]) % 1.0
        out = np.zeros((n, 12))
        if spins is None:
            q1, q2 = self._leg_references(p, scale)
        else:
            spin = np.asarray(spins, np.float64)[:, None]
            half = 0.5 * self.cfg.stride_gain * spin * (0.5 * self.period) * np.array(HIP_X)
            stance = p < 0.5
            y = np.where(
                stance,
                half - 2 * half * (p / 0.5),
                -half + 2 * half * (1 - np.cos(np.pi * (p - 0.5) / 0.5)) / 2,
            )
            x, z = self._foot_xzs(p, scale)
            out[:, 0::3] = np.arctan2(y, -z)
            q1, q2 = self._planar_iks(x, -np.hypot(y, z))
        out[:, 1::3] = q1
        out[:, 2::3] = q2
        return out

    def _foot_xzs(
        self, p: np.ndarray, scale: np.ndarray | float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """The batch form of :meth:`_foot_xz`: foot (x, z) (m) at leg phases ``p`` (any shape),
        step lengths scaled by ``scale`` (broadcast with ``p``)."""
        half = self.step_length * scale / 2
        stance = p < 0.5
        s = np.where(stance, p / 0.5, (p - 0.5) / 0.5)
        x = np.where(stance, half - 2 * half * s, -half + 2 * half * (1 - np.cos(np.pi * s)) / 2)
        z = np.where(stance, 0.0, self.cfg.swing_height * np.sin(np.pi * s))
        return x + self.x0, z + self.z0

    @staticmethod
    def _planar_iks(x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The batch form of :meth:`_planar_ik`."""
        l1, l2 = robot.UPPER_LEG, robot.LOWER_LEG
        c2 = np.minimum(1.0, np.maximum(-1.0, (x * x + z * z - l1 * l1 - l2 * l2) / (2 * l1 * l2)))
        q2 = np.arccos(c2)
        q1 = np.arctan2(x, -z) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
        return q1, q2

    def _leg_references(
        self, p: np.ndarray, scale: np.ndarray | float = 1.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hip pitch and knee (rad) of legs at leg phases ``p`` (any shape; the results have
        its shape), step lengths scaled by ``scale`` (broadcast with ``p``): the batch form of
        :meth:`_leg_reference`."""
        return self._planar_iks(*self._foot_xzs(p, scale))

    def joint_velocity(self, phase: float, dt: float = 1e-3) -> np.ndarray:
        """(12,) reference joint velocities (rad/s) by central differences."""
        dp = dt / self.period
        return (self.joint_reference(phase + dp) - self.joint_reference(phase - dp)) / (2 * dt)

    def contact_reference(self, phase: float) -> np.ndarray:
        """(4,) bool: which feet are in stance at ``phase``."""
        return self.leg_phase(phase) < 0.5


def phase_vector(phase: float) -> np.ndarray:
    """(2,) the phase clock (sin 2 pi p, cos 2 pi p) of fig. S23."""
    a = 2 * np.pi * phase
    return np.array([np.sin(a), np.cos(a)])
