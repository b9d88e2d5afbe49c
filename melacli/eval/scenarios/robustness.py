"""Robustness scenarios (fig. S15, S4): robot mass, motor failure, a slippery floor, a box
impact, a cliff, and pushes on the trunk (not in the paper)."""

from __future__ import annotations

import math
from typing import Any, Literal

import mujoco
import numpy as np
from pydantic import Field, field_validator

from melacli.env import robot
from melacli.env.poses import rpy_to_quat
from melacli.eval import metrics as em
from melacli.eval.scenarios.base import (
    TRUNK_HALF_WIDTH,
    WORLD,
    DisturbanceParams,
    LocomotionParams,
    ScenarioParams,
    _on_policy_grid,
)
from melacli.eval.scenarios.locomotion import DisturbanceScenario, LocomotionScenario


# --- robustness (fig. S15, S4) -------------------------------------------------------------------
class MassParams(LocomotionParams):
    scale: float = Field(1.0, ge=0.2, le=3.0, description="robot mass / 40 kg")


class Mass(LocomotionScenario):
    """Every robot body's mass and inertia scaled by ``scale`` (fig. S15A-B); ``--set
    pose=prone`` makes it the figure's fall recovery and trotting."""

    Params = MassParams

    def edit_model(self, m, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, MassParams)
        scale_robot_mass(m, p.scale)


def scale_robot_mass(m: mujoco.MjModel, scale: float) -> None:
    """Scale the mass and inertia of every body of the robot, then recompute the derived
    constants with ``mj_setConst`` on a scratch MjData (it overwrites that data's qpos)."""
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.TRUNK_BODY)
    bodies = np.flatnonzero(m.body_rootid == trunk)
    m.body_mass[bodies] *= scale
    m.body_inertia[bodies] *= scale
    mujoco.mj_setConst(m, mujoco.MjData(m))


def robot_mass(m: mujoco.MjModel) -> float:
    """Total mass of the robot's bodies (kg)."""
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.TRUNK_BODY)
    return float(m.body_subtreemass[trunk])


class MotorParams(DisturbanceParams):
    legs: Literal["front", "rear"] = Field("front", description="which legs lose torque")
    duration_s: float = Field(1.0, gt=0, le=10, description="zero-torque time (s, 0.04 grid)")

    @field_validator("duration_s")
    @classmethod
    def _grid_d(cls, v: float) -> float:
        return _on_policy_grid(v, "duration_s")


def leg_actuators(m: mujoco.MjModel, legs: str) -> np.ndarray:
    """Actuator ids of the front (FL, FR) or rear (HL, HR) legs."""
    names = ("FL", "FR") if legs == "front" else ("HL", "HR")
    ids = [
        mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)
        for n in robot.JOINT_NAMES
        if n.split("_")[0] in names
    ]
    return np.array(ids)


def policy_step_window(env: Any, t: float, at_s: float, duration_s: float) -> tuple[bool, bool]:
    """For a hook at time ``t``: (this policy step starts the window ``[at_s, at_s +
    duration_s)``, this step lies inside it), counted in whole policy steps of ``env.period``."""
    k = int(round(t / env.period))
    k0 = int(round(at_s / env.period))
    return k == k0, k0 <= k < k0 + int(round(duration_s / env.period))


class MotorFailure(DisturbanceScenario):
    """The front or rear legs' motors give zero torque for ``duration_s`` from ``at_s``
    (fig. S15C-D): their PD gain and bias are zeroed at the policy-step boundary, so the
    window is exact to the 1 ms physics step."""

    Params = MotorParams

    def hook(self, env, t, p, state):  # type: ignore[no-untyped-def]
        super().hook(env, t, p, state)
        assert isinstance(p, MotorParams)
        m = env.model
        if "ids" not in state:
            state["ids"] = leg_actuators(m, p.legs)
            state["gain"] = m.actuator_gainprm[state["ids"]].copy()
            state["bias"] = m.actuator_biasprm[state["ids"]].copy()
        _, active = policy_step_window(env, t, p.at_s, p.duration_s)
        ids = state["ids"]
        if active:
            m.actuator_gainprm[ids] = 0.0
            m.actuator_biasprm[ids] = 0.0
        else:
            m.actuator_gainprm[ids] = state["gain"]
            m.actuator_biasprm[ids] = state["bias"]


def set_floor_friction(spec: mujoco.MjSpec, friction: float) -> None:
    """Set the floor's sliding friction (its torsional and rolling friction kept); the floor
    has priority 1, so its friction is every contact's with it."""
    floor = spec.geom("floor")
    floor.friction = [friction, floor.friction[1], floor.friction[2]]


class SlipperyParams(LocomotionParams):
    friction: float = Field(0.1, gt=0, le=2, description="floor sliding friction")
    allow_falls: bool = Field(True, description="a recovered fall still counts as success")


class Slippery(LocomotionScenario):
    """Floor friction 0.1 (fig. S4C); the floor has priority 1, so its friction governs."""

    Params = SlipperyParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SlipperyParams)
        set_floor_friction(spec, p.friction)


class BoxParams(DisturbanceParams):
    mass_kg: float = Field(20.0, gt=0, le=200, description="box mass (kg)")
    speed_m_s: float = Field(8.0, gt=0, le=30, description="box speed toward the trunk (m/s)")
    size_m: float = Field(0.3, gt=0.05, le=1, description="box edge length (m)")
    gap_m: float = Field(0.3, gt=0, le=3, description="box-to-trunk gap at launch (m)")
    side: Literal["left", "right"] = Field("left", description="side the box comes from")


BOX_BODY = "impact_box"
BOX_PARK = (-30.0, -30.0)  # m: where the box waits before its launch


class BoxImpact(DisturbanceScenario):
    """A free 20 kg box, launched at ``at_s`` from beside the trunk at 8 m/s toward it
    (fig. S4D); until then it rests far away."""

    Params = BoxParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, BoxParams)
        h = p.size_m / 2
        b = spec.worldbody.add_body(name=BOX_BODY, pos=[*BOX_PARK, h])
        b.add_freejoint(name=f"{BOX_BODY}_free")
        b.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[h, h, h],
            mass=p.mass_kg,
            rgba=[0.8, 0.2, 0.2, 1],
            **WORLD,
        )

    def hook(self, env, t, p, state):  # type: ignore[no-untyped-def]
        super().hook(env, t, p, state)
        assert isinstance(p, BoxParams)
        if abs(t - p.at_s) < env.period / 2 and not state.get("launched"):
            launch_box(env, p)
            state["launched"] = True


def launch_box(env: Any, p: BoxParams) -> None:
    """Put the box beside the trunk (same height) and give it ``speed_m_s`` toward it."""
    m, d = env.model, env.physics.data
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"{BOX_BODY}_free")
    qa, va = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
    base = env.physics.base_pos()
    yaw = env.physics.yaw()
    sign = 1.0 if p.side == "left" else -1.0
    side = np.array([-math.sin(yaw), math.cos(yaw), 0.0]) * sign  # heading-frame +-y
    pos = base + side * (TRUNK_HALF_WIDTH + p.gap_m + p.size_m / 2)
    d.qpos[qa : qa + 3] = pos
    d.qpos[qa + 3 : qa + 7] = rpy_to_quat(0.0, 0.0, yaw)
    d.qvel[va : va + 3] = -side * p.speed_m_s
    d.qvel[va + 3 : va + 6] = 0.0
    mujoco.mj_forward(m, d)


class CliffParams(LocomotionParams):
    episode_s: float = Field(12.0, gt=0, le=120, description="episode length (s)")
    height_m: float = Field(1.0, gt=0, le=3, description="drop height (m)")
    edge_m: float = Field(0.8, gt=0.45, le=10, description="edge at x (m) ahead of the start")


class Cliff(DisturbanceScenario):
    """The robot starts on a platform ``height_m`` high and trots off its edge (fig. S4E)."""

    Params = CliffParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, CliffParams)
        back = 3.0
        spec.worldbody.add_geom(
            name="platform",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[(back + p.edge_m) / 2, 2.0, p.height_m / 2],
            pos=[(p.edge_m - back) / 2, 0, p.height_m / 2],
            rgba=[0.45, 0.5, 0.55, 1],
            **WORLD,
        )

    def begin(self, env, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, CliffParams)
        d = env.physics.data
        d.qpos[env.physics.idx.root_qpos + 2] += p.height_m  # stand on the platform
        mujoco.mj_forward(env.model, d)

    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        """The first step end at which the trunk centre is beyond the edge."""
        assert isinstance(p, CliffParams)
        past = np.flatnonzero(tr["base_pos"][:, 0] > p.edge_m) if len(tr) else []
        return float(tr["time"][past[0]]) if len(past) else None

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The trunk goes over the edge, then, as for every disturbance, posture is restored
        within max_restore_s (3 s) and trotting resumes within max_resume_s (3 s), and the robot
        ends upright on the lower floor (last second)."""
        return DisturbanceScenario.success(self, tr, p)


class PushParams(DisturbanceParams):
    force_n: float = Field(200.0, gt=0, le=5000, description="push force on the trunk (N)")
    duration_s: float = Field(0.2, gt=0, le=5, description="push duration (s, 0.04 grid)")
    direction: Literal["left", "right", "front", "back"] = Field(
        "left", description="where the push sends the trunk, in its heading frame at the push"
    )
    turning: bool = Field(
        False,
        description="push while turning: the goal circles turn_deg to the left of the heading "
        "(gated policies observe it; a trotting expert does not see goals)",
    )
    turn_deg: float = Field(60.0, gt=0, lt=180, description="goal bearing while turning (deg)")
    recover_s: float = Field(
        3.0, gt=0, le=30, description="a fall must be recovered and trotting resumed within (s)"
    )
    friction: float = Field(
        1.0,
        gt=0,
        le=2,
        description="floor sliding friction (1.0: the scene's; 0.1: pushed on slippery's floor, "
        "where a push trips the robot as fig. S4C's floor did)",
    )

    @field_validator("duration_s")
    @classmethod
    def _grid_d(cls, v: float) -> float:
        return _on_policy_grid(v, "duration_s")


PUSH_DIRECTIONS = {"left": 90.0, "right": -90.0, "front": 0.0, "back": 180.0}
"""Push direction -> angle from the heading (deg, counter-clockwise)."""


class Push(DisturbanceScenario):
    """A horizontal force of ``force_n`` on the trunk's centre of mass for ``duration_s`` from
    ``at_s``, sideways or fore-aft in the heading frame at the push (lateral and frontal pushes
    of legged_gym / Playground training, here as a test), while trotting straight or turning.
    The force is MuJoCo's ``xfrc_applied`` on the trunk, set at the policy-step boundaries, so
    it acts for exactly ``duration_s * 1000`` physics steps; the impulse is ``force_n *
    duration_s`` (N s; 200 N for 0.2 s changes a 40 kg robot's speed by 1 m/s)."""

    Params = PushParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, PushParams)
        if p.friction != 1.0:
            set_floor_friction(spec, p.friction)

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, PushParams)
        if not p.turning:
            return super().goal_at(env, t, p, state)
        yaw = 0.0 if env is None else env.physics.yaw()
        base = np.zeros(2) if env is None else env.physics.base_pos()[:2]
        a = yaw + math.radians(p.turn_deg)
        return base + p.lead_m * np.array([math.cos(a), math.sin(a)])

    def hook(self, env, t, p, state):  # type: ignore[no-untyped-def]
        super().hook(env, t, p, state)
        assert isinstance(p, PushParams)
        first, active = policy_step_window(env, t, p.at_s, p.duration_s)
        if first:
            a = env.physics.yaw() + math.radians(PUSH_DIRECTIONS[p.direction])
            state["force"] = p.force_n * np.array([math.cos(a), math.sin(a), 0.0])
        frc = env.physics.data.xfrc_applied[env.physics.idx.trunk]
        frc[:3] = state["force"] if active else 0.0
        frc[3:] = 0.0

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """No fall from the push on and ends upright (last second), or a fall after the push
        whose posture is restored and trotting resumed within recover_s (3 s) of the push's
        end, ending upright."""
        assert isinstance(p, PushParams)
        if not em.ends_upright(tr):
            return False
        r = em.restore_time(tr, p.at_s)
        if r is None:
            return False
        if r == 0.0:
            return True  # never lost posture
        s = em.resume_time(tr, p.at_s + r)
        return s is not None and r + s <= p.duration_s + p.recover_s
