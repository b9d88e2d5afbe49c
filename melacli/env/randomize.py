"""Domain randomisation of one env (``env.randomize``): the robot, floor and servo drawn per
episode, noisy observations, late actions and pushes within episodes.

Per episode (at ``reset``), from a generator seeded by the env's own (so the same seed gives the
same draws):

- floor sliding friction (the floor has priority 1, so its friction is the contact's);
- every robot body's mass and inertia scaled by one factor, and the trunk's centre of mass
  moved horizontally in a random direction (then ``mj_setConst`` on a scratch ``MjData``);
- per joint: the torque limit (motor strength), the PD stiffness and the damping scaled;
- whether this episode's actions act one policy step late (latency);
- when the first push comes.

Per step: Gaussian noise on the observation (per-field standard deviations :data:`OBS_NOISE_STD`
times ``obs_noise``) and, during a push, a horizontal force on the trunk (``xfrc_applied``) of a
random size, direction and duration; the next push follows after a random interval.

:data:`DRAW_NAMES` orders the per-episode draws that :meth:`Randomizer.reset` returns; the
trainer appends them to ``randomization.csv`` in the run folder.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from melacli.env import layout
from melacli.env.config import RandomizeConfig

OBS_NOISE_STD = {
    "joint_pos": 0.01,  # rad
    "gravity": 0.02,  # unit vector
    "ang_vel": 0.1,  # rad/s
    "lin_vel": 0.05,  # m/s
    "goal": 0.02,  # m
}
"""Standard deviation of the observation noise per field at ``obs_noise = 1``."""

DRAW_NAMES = (
    "floor_friction",
    "mass_scale",
    "com_dx_m",
    "com_dy_m",
    "motor_strength_mean",
    "kp_scale_mean",
    "kd_scale_mean",
    "latency",
    "first_push_s",
)
"""The per-episode draws, in the order of :meth:`Randomizer.reset`'s vector."""


def _noise_std() -> np.ndarray:
    std = np.zeros(layout.OBS_DIM)
    for f, s in OBS_NOISE_STD.items():
        std[layout.FIELDS[f]] = s
    return std


class Randomizer:
    """The randomisation of one env: owns the nominal model values it scales.

    Args:
        model: the env's own ``MjModel`` (edited in place each episode).
        actuators: (12,) actuator ids in joint order.
        trunk: the trunk's body id.
        motor: the env's :class:`melacli.env.motor.MotorModel` (its ``strength`` is set).
        cfg: the ranges.
        period: the policy period (s).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        actuators: np.ndarray,
        trunk: int,
        motor: Any,
        cfg: RandomizeConfig,
        period: float,
    ) -> None:
        self.cfg = cfg
        self.model = model
        self.motor = motor
        self.period = period
        self.acts = np.asarray(actuators)
        self.trunk = int(trunk)
        self.floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self.bodies = np.flatnonzero(model.body_rootid == trunk)
        self._friction0 = float(model.geom_friction[self.floor, 0]) if self.floor >= 0 else 1.0
        self._mass0 = model.body_mass[self.bodies].copy()
        self._inertia0 = model.body_inertia[self.bodies].copy()
        self._ipos0 = model.body_ipos[self.trunk].copy()
        self._gain0 = model.actuator_gainprm[self.acts, 0].copy()
        self._bias0 = model.actuator_biasprm[self.acts, 1:3].copy()
        self._std = _noise_std() * cfg.obs_noise
        self._scratch = mujoco.MjData(model)  # for mj_setConst
        self.rng = np.random.default_rng(0)
        self.latency = False
        self._prev: np.ndarray | None = None
        self._push_start = math.inf  # s
        self._push_end = -math.inf
        self._force = np.zeros(3)
        self._pushing = False
        self.draws = np.zeros(len(DRAW_NAMES))

    # --- per episode ---------------------------------------------------------------------
    def reset(self, parent: np.random.Generator) -> np.ndarray:
        """Draw and apply this episode's values (a generator seeded from ``parent``); returns
        the draws (len(DRAW_NAMES),) in the order of :data:`DRAW_NAMES`."""
        c = self.cfg
        self.rng = rng = np.random.default_rng(int(parent.integers(2**63)))
        u = rng.uniform
        friction = u(*c.floor_friction)
        mass = u(*c.mass_scale)
        r, ang = u(*c.com_shift_m), u(-math.pi, math.pi)
        dx, dy = r * math.cos(ang), r * math.sin(ang)
        n = len(self.acts)
        strength = u(*c.motor_strength, n)
        kp = u(*c.kp_scale, n)
        kd = u(*c.kd_scale, n)
        self.latency = bool(rng.random() < c.latency_prob)
        first = u(*c.push_interval_s)
        self._apply(friction, mass, dx, dy, strength, kp, kd)
        self._prev = None
        self._pushing = False  # the env's reset cleared xfrc_applied
        self._set_push(first, None)
        self.draws = np.array(
            [
                friction,
                mass,
                dx,
                dy,
                strength.mean(),
                kp.mean(),
                kd.mean(),
                float(self.latency),
                first,
            ]
        )
        return self.draws.copy()

    def _apply(
        self,
        friction: float,
        mass: float,
        dx: float,
        dy: float,
        strength: np.ndarray,
        kp: np.ndarray,
        kd: np.ndarray,
    ) -> None:
        m = self.model
        if self.floor >= 0:
            m.geom_friction[self.floor, 0] = friction
        m.body_mass[self.bodies] = self._mass0 * mass
        m.body_inertia[self.bodies] = self._inertia0 * mass
        m.body_ipos[self.trunk] = self._ipos0 + np.array([dx, dy, 0.0])
        mujoco.mj_setConst(m, self._scratch)  # it overwrites the qpos of the data it gets
        gain = self._gain0 * kp
        m.actuator_gainprm[self.acts, 0] = gain
        m.actuator_biasprm[self.acts, 1] = -gain
        m.actuator_biasprm[self.acts, 2] = self._bias0[:, 1] * kd
        self.motor.set_strength(strength)

    # --- per step ------------------------------------------------------------------------
    def delay(self, action: np.ndarray) -> np.ndarray:
        """The action to apply now: this one, or the previous one under latency."""
        if not self.latency:
            return action
        out = action if self._prev is None else self._prev
        self._prev = np.array(action, dtype=np.float64)
        return out

    def noise(self) -> np.ndarray:
        """(25,) observation noise for one step (zeros where the field has none)."""
        if self.cfg.obs_noise == 0.0:
            return np.zeros(layout.OBS_DIM)
        return self.rng.standard_normal(layout.OBS_DIM) * self._std

    def push(self, data: mujoco.MjData, t: float) -> None:
        """Set the trunk's push force for the policy step starting at ``t`` (s)."""
        on = self._push_start <= t + 1e-9 < self._push_end
        if t + 1e-9 >= self._push_end:
            self._set_push(self.rng.uniform(*self.cfg.push_interval_s), t)
            on = self._push_start <= t + 1e-9 < self._push_end
        if on != self._pushing:
            data.xfrc_applied[self.trunk, :3] = self._force if on else 0.0
            self._pushing = on

    def _set_push(self, after: float, t: float | None) -> None:
        """Schedule the next push ``after`` s from ``t`` (None: from the episode start)."""
        c, rng = self.cfg, self.rng
        start = (self._push_end if t is not None and math.isfinite(self._push_end) else 0.0) + after
        steps = max(1, int(round(rng.uniform(*c.push_duration_s) / self.period)))
        size, ang = rng.uniform(*c.push_force_n), rng.uniform(-math.pi, math.pi)
        # on the policy grid: a push covers whole policy steps
        k0 = max(1, int(math.ceil(start / self.period - 1e-9)))
        self._push_start = k0 * self.period
        self._push_end = (k0 + steps) * self.period
        self._force = np.array([size * math.cos(ang), size * math.sin(ang), 0.0])

    # --- exact save / restore --------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        m = self.model
        return {
            "rng": self.rng.bit_generator.state,
            "latency": self.latency,
            "prev": None if self._prev is None else self._prev.copy(),
            "push": (self._push_start, self._push_end, self._force.copy(), self._pushing),
            "draws": self.draws.copy(),
            "model": {
                "friction": float(m.geom_friction[self.floor, 0]) if self.floor >= 0 else 1.0,
                "mass": float(m.body_mass[self.bodies[0]] / self._mass0[0]),
                "com": (m.body_ipos[self.trunk] - self._ipos0)[:2].copy(),
                "strength": self.motor.strength.copy(),
                "kp": m.actuator_gainprm[self.acts, 0] / self._gain0,
                "kd": m.actuator_biasprm[self.acts, 2] / self._bias0[:, 1],
            },
        }

    def set_state(self, s: dict[str, Any]) -> None:
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = s["rng"]
        self.latency = bool(s["latency"])
        self._prev = None if s["prev"] is None else np.array(s["prev"])
        start, end, force, pushing = s["push"]
        self._push_start, self._push_end = float(start), float(end)
        self._force = np.array(force)
        self._pushing = bool(pushing)
        self.draws = np.array(s["draws"])
        md = s["model"]
        com = np.asarray(md["com"])
        self._apply(
            md["friction"],
            md["mass"],
            float(com[0]),
            float(com[1]),
            np.asarray(md["strength"]),
            np.asarray(md["kp"]),
            np.asarray(md["kd"]),
        )
