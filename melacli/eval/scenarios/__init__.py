"""The paper's test scenarios: a registry of named, parameterised scenarios for ``mela eval``.

Each :class:`Scenario` has a params model (``--set key=value`` for each field, validated with
bounds), the task whose environment it runs in, a model builder (terrain and objects added to
``robots/jueying/scene.xml`` with ``mujoco.MjSpec``), reset options, a per-step ``hook`` that
moves the target and applies disturbances, and a ``success`` rule stated in its docstring.

Conventions:

- Every episode starts at the origin facing +x (yaw 0), so "ahead" is +x and "left" is +y.
- Terminations are off: the evaluation keeps running after a fall to see whether the policy
  recovers; falls are counted from the trace (``melacli.eval.metrics``).
- The target: target-following scenarios move ``env.goal`` along the scenario's path; in the
  trotting scenarios the goal is a carrot ``lead_m`` ahead of the trunk on the line y = 0 (used
  by MELA/MoE policies, which observe a goal; trotting experts do not see it). The hook runs
  before each 40 ms policy step, so the observed goal lags its path by one step.
- Timing resolution: a hook runs at policy-step boundaries (every 40 physics steps of 1 ms).
  Disturbance times (``at_s``) and durations must be multiples of the 0.04 s policy period; the
  motor failure is then exact at the 1 kHz physics rate: the actuators' gains are zero for
  exactly ``duration_s * 1000`` physics steps (1000 for 1 s), from physics step
  ``at_s * 1000`` on.
- Collision bits: world geoms contype=2 conaffinity=3; free gravel stones and planks
  contype=2 conaffinity=1 (they touch the floor and the robot, not each other). Gravel and
  planks use MuJoCo's sleep: they start asleep and wake when touched; the robot never sleeps.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Literal

import mujoco
import numpy as np
from pydantic import Field, ValidationError, field_validator

from melacli.config import StrictModel, apply_overrides
from melacli.env import robot
from melacli.env.poses import FALL_POSES, POSES, rpy_to_quat
from melacli.errors import MelaError
from melacli.eval import metrics as em

POSE_CHOICES = ("gait", *POSES)
TRUNK_GEOM = "trunk_geom"
TRUNK_HALF_WIDTH = robot.BODY_SIZE[1] / 2  # m
POLICY_PERIOD = 0.04  # s, the env's default 25 Hz

WORLD = {"contype": 2, "conaffinity": 3}
LOOSE = {"contype": 2, "conaffinity": 1}  # free stones/planks: not with each other


# ------------------------------------------------------------------------------------ params
class ScenarioParams(StrictModel):
    """Parameters every scenario has."""

    episode_s: float = Field(10.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("gait", description="initial pose: gait or a fall pose of fig. S26")

    @field_validator("pose")
    @classmethod
    def _known_pose(cls, v: str) -> str:
        if v not in POSE_CHOICES:
            raise ValueError(f"'{v}' unknown; choose one of {', '.join(POSE_CHOICES)}")
        return v


class LocomotionParams(ScenarioParams):
    """Trotting forward along +x."""

    lead_m: float = Field(1.0, gt=0, le=6, description="carrot goal this far ahead (m)")
    min_speed_frac: float = Field(
        0.5, ge=0, le=2, description="success needs mean forward speed >= this x reference"
    )
    allow_falls: bool = Field(False, description="a recovered fall still counts as success")
    max_restore_s: float = Field(3.0, gt=0, description="posture restored within (s)")
    max_resume_s: float = Field(3.0, gt=0, description="trotting resumed within (s)")


def _on_policy_grid(v: float, what: str) -> float:
    k = v / POLICY_PERIOD
    if abs(k - round(k)) > 1e-6:
        raise ValueError(f"{what} {v} s is not a multiple of the {POLICY_PERIOD} s policy period")
    return v


class DisturbanceParams(LocomotionParams):
    """A disturbance at ``at_s``."""

    at_s: float = Field(3.0, ge=0, le=100, description="time of the disturbance (s, 0.04 grid)")

    @field_validator("at_s")
    @classmethod
    def _grid(cls, v: float) -> float:
        return _on_policy_grid(v, "at_s")


# ----------------------------------------------------------------------------------- scenario
class Scenario:
    """A named test: a params model, a task, a model builder, hooks and a success rule.

    Subclasses override the pieces they need. Per-episode state (e.g. saved actuator gains)
    lives in the ``state`` dict the runner passes to :meth:`begin` and :meth:`hook`.
    """

    Params: type[ScenarioParams] = ScenarioParams
    task: str = "trotting"
    tracks_target: bool = False  # report heading / distance errors to the target

    def __init__(self, name: str, description: str, **defaults: Any) -> None:
        self.name = name
        self.description = description
        self.defaults = defaults
        self.params()  # the defaults must validate

    # --- parameters ----------------------------------------------------------------------
    def param_names(self) -> list[str]:
        return list(self.Params.model_fields)

    def params(self, overrides: Sequence[str] = ()) -> ScenarioParams:
        """The params from the defaults and ``key=value`` overrides; MelaError if invalid."""
        data = apply_overrides(dict(self.defaults), list(overrides))
        try:
            return self.Params.model_validate(data)
        except ValidationError as e:
            raise MelaError(self._format_error(e)) from None

    def _format_error(self, err: ValidationError) -> str:
        lines = []
        for e in err.errors():
            key = ".".join(str(p) for p in e["loc"]) or "(root)"
            if e["type"] == "extra_forbidden":
                lines.append(
                    f"--set {key}: scenario '{self.name}' has no such parameter; "
                    f"valid: {', '.join(self.param_names())}"
                )
            else:
                msg = e["msg"].removeprefix("Value error, ")
                lines.append(f"--set {key}: {msg} (scenario '{self.name}')")
        return "\n".join(lines)

    @property
    def success_rule(self) -> str:
        """The success rule in words (the docstring of :meth:`success`)."""
        doc = type(self).success.__doc__ or ""
        return " ".join(doc.split())

    # --- environment ---------------------------------------------------------------------
    def env_config(self, p: ScenarioParams) -> dict[str, Any]:
        """Overrides of the task's EnvConfig."""
        return {
            "episode_s": p.episode_s,
            "terminate_on_body_contact": False,
            "terminate_on_tilt": False,
        }

    def build_model(self, p: ScenarioParams, rng: np.random.Generator) -> mujoco.MjModel:
        """Compile the scene with this scenario's terrain and objects."""
        spec = mujoco.MjSpec.from_file(str(robot.scene_path()))
        spec.body(robot.TRUNK_BODY).sleep = mujoco.mjtSleepPolicy.mjSLEEP_NEVER
        self.edit_spec(spec, p, rng)
        m = spec.compile()
        self.edit_model(m, p)
        return m

    def edit_spec(self, spec: mujoco.MjSpec, p: ScenarioParams, rng: np.random.Generator) -> None:
        """Add geoms and bodies (before compiling)."""

    def edit_model(self, m: mujoco.MjModel, p: ScenarioParams) -> None:
        """Change the compiled model (masses, ...)."""

    def reset_options(self, p: ScenarioParams, episode: int) -> dict[str, Any]:
        """Options for ``env.reset``: the start pose, yaw 0, the first goal."""
        opts: dict[str, Any] = {"pose": p.pose, "yaw": 0.0}
        g = self.goal_at(None, 0.0, p, {})
        if g is not None:
            opts["goal"] = g
        return opts

    def begin(self, env: Any, p: ScenarioParams, state: dict[str, Any]) -> None:
        """Called once after ``env.reset`` and before the first step."""

    def hook(self, env: Any, t: float, p: ScenarioParams, state: dict[str, Any]) -> None:
        """Called before each policy step starting at time ``t`` (s): moves the goal."""
        g = self.goal_at(env, t, p, state)
        if g is not None:
            env.goal = g

    def goal_at(
        self, env: Any | None, t: float, p: ScenarioParams, state: dict[str, Any]
    ) -> np.ndarray | None:
        """The goal (2,) in the world at time ``t``; None leaves the env's goal as it is.
        ``env`` is None for the initial goal (the robot at the origin)."""
        return None

    # --- judging ---------------------------------------------------------------------------
    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        """When the disturbance happened (s); 0 for a start in a fall pose; None if none."""
        return 0.0 if tr.started_fallen else None

    def extra_metrics(self, tr: em.Trace, p: ScenarioParams) -> dict[str, float]:
        """Scenario-specific figures beside the common ones."""
        return {}

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """Ends upright (every step of the last second)."""
        return em.ends_upright(tr)


# ------------------------------------------------------------------------- trotting scenarios
class LocomotionScenario(Scenario):
    """Trotting forward on some ground, with a carrot goal ahead."""

    Params = LocomotionParams
    task = "trotting"

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        x = 0.0 if env is None else float(env.physics.base_pos()[0])
        return np.array([x + p.lead_m, 0.0])

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """No fall (unless allow_falls) and ends upright (last second), and the mean forward
        speed is at least min_speed_frac (0.5) of the reference speed (0.3 m/s); a start in a
        fall pose must first restore posture within max_restore_s, and the speed is then
        averaged from the restore instant on."""
        assert isinstance(p, LocomotionParams)
        t0 = 0.0
        if tr.started_fallen:
            r = em.restore_time(tr, 0.0)
            if r is None or r > p.max_restore_s:
                return False
            t0 = r
        if not p.allow_falls and em.fall_count(tr) > 0:
            return False
        if not em.ends_upright(tr):
            return False
        v = tr["forward_speed"][tr["time"] >= t0]
        return bool(len(v) and v.mean() >= p.min_speed_frac * tr.reference_speed)


class DisturbanceScenario(LocomotionScenario):
    """Trotting with a disturbance at ``at_s``."""

    Params = DisturbanceParams

    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        assert isinstance(p, DisturbanceParams)
        return p.at_s

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """After the disturbance, posture is restored within max_restore_s (3 s) and trotting
        resumes within max_resume_s (3 s) of that (see melacli.eval.metrics), and the robot ends
        upright (last second); a fall in between is allowed if recovered."""
        assert isinstance(p, LocomotionParams)
        t_d = self.disturbance_time(tr, p)
        if t_d is None:
            return False
        r = em.restore_time(tr, t_d)
        if r is None or r > p.max_restore_s:
            return False
        s = em.resume_time(tr, t_d + r)
        return s is not None and s <= p.max_resume_s and em.ends_upright(tr)


# --- terrain (fig. S14) -------------------------------------------------------------------------
class FieldParams(LocomotionParams):
    """Objects spread over a field ahead of the robot."""

    episode_s: float = Field(15.0, gt=0, le=120, description="episode length (s)")
    field_start_m: float = Field(0.6, ge=0.3, le=10, description="field starts at x (m)")
    field_length_m: float = Field(4.0, gt=0, le=20, description="field length along x (m)")
    field_width_m: float = Field(1.6, gt=0, le=10, description="field width along y (m)")


def _field_xy(
    p: FieldParams, rng: np.random.Generator, n: int, reach: np.ndarray | float = 0.0
) -> np.ndarray:
    """(n, 2) object centres in the field; an object reaching ``reach`` m (along x) from its
    centre is pushed ahead so that none starts under the robot (x >= field_start_m)."""
    x = p.field_start_m + rng.uniform(0, p.field_length_m, n)
    y = rng.uniform(-p.field_width_m / 2, p.field_width_m / 2, n)
    x = np.maximum(x, p.field_start_m + np.asarray(reach))
    return np.stack([x, y], axis=1)


def _quat(roll: float, pitch: float, yaw: float) -> list[float]:
    return rpy_to_quat(roll, pitch, yaw).tolist()


class GravelParams(FieldParams):
    n_stones: int = Field(120, ge=0, le=2000, description="number of free cubes")
    sizes_m: list[float] = Field(
        [0.02, 0.035, 0.05], min_length=1, description="cube edge lengths drawn from (m)"
    )
    density: float = Field(2500.0, gt=0, description="stone density (kg/m^3)")


class Gravel(LocomotionScenario):
    """Free cubes of 0.02, 0.035 and 0.05 m (fig. S14A)."""

    Params = GravelParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, GravelParams)
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        xy = _field_xy(p, rng, p.n_stones, reach=0.05)
        sizes = rng.choice(np.asarray(p.sizes_m), p.n_stones)
        yaws = rng.uniform(-np.pi, np.pi, p.n_stones)
        for i in range(p.n_stones):
            h = float(sizes[i]) / 2
            b = spec.worldbody.add_body(
                name=f"stone{i}", pos=[*xy[i], h], quat=_quat(0, 0, float(yaws[i]))
            )
            b.sleep = mujoco.mjtSleepPolicy.mjSLEEP_INIT
            b.add_freejoint()
            b.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[h, h, h],
                density=p.density,
                rgba=[0.5, 0.45, 0.4, 1],
                **LOOSE,
            )


class SlabParams(FieldParams):
    n_slabs: int = Field(16, ge=0, le=500, description="number of slabs")
    max_tilt_deg: float = Field(25.0, ge=0, le=60, description="max roll/pitch of a slab (deg)")
    top_m: tuple[float, float] = Field((0.05, 0.15), description="range of slab top heights (m)")


class InclinedSlabs(LocomotionScenario):
    """Static 0.4 x 0.4 x 0.2 m slabs at random orientations, partly sunk (fig. S14B)."""

    Params = SlabParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SlabParams)
        half = np.array([0.2, 0.2, 0.1])
        xy = _field_xy(p, rng, p.n_slabs, reach=0.3)
        lim = math.radians(p.max_tilt_deg)
        for i in range(p.n_slabs):
            r, pt, y = rng.uniform(-lim, lim), rng.uniform(-lim, lim), rng.uniform(-np.pi, np.pi)
            q = rpy_to_quat(r, pt, y)
            mat = np.empty(9)
            mujoco.mju_quat2Mat(mat, q)
            reach = float(np.abs(mat.reshape(3, 3)[2]) @ half)  # highest point above centre
            top = rng.uniform(*p.top_m)
            spec.worldbody.add_geom(
                name=f"slab{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=half.tolist(),
                pos=[*xy[i], top - reach],
                quat=q.tolist(),
                rgba=[0.6, 0.6, 0.55, 1],
                **WORLD,
            )


class SeesawParams(LocomotionParams):
    episode_s: float = Field(15.0, gt=0, le=120, description="episode length (s)")
    max_deg: float = Field(10.0, gt=0, le=30, description="max inclination of the seesaw (deg)")
    start_m: float = Field(0.6, ge=0.45, le=10, description="low end of the plank at x (m)")
    length_m: float = Field(3.0, gt=0.5, le=10, description="plank length (m)")
    width_m: float = Field(1.0, gt=0.3, le=5, description="plank width (m)")
    mass_kg: float = Field(30.0, gt=0, le=500, description="plank mass (kg)")


class Seesaw(LocomotionScenario):
    """A plank on a hinge tipping between -max_deg and +max_deg (fig. S14C)."""

    Params = SeesawParams
    THICK = 0.05

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SeesawParams)
        th = math.radians(p.max_deg)
        half_l = p.length_m / 2
        x_pivot = p.start_m + half_l * math.cos(th)
        z_pivot = half_l * math.sin(th) + self.THICK / 2 * math.cos(th)
        b = spec.worldbody.add_body(name="seesaw", pos=[x_pivot, 0, z_pivot], quat=_quat(0, -th, 0))
        # qpos0 = ref = -th is the body's pose as written: low end (-x) on the floor
        b.add_joint(
            name="seesaw_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            ref=-th,
            range=[-th, th],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=5.0,
        )
        b.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half_l, p.width_m / 2, self.THICK / 2],
            mass=p.mass_kg,
            rgba=[0.55, 0.4, 0.25, 1],
            **WORLD,
        )
        spec.worldbody.add_geom(  # the fulcrum, visual only
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.05, p.width_m / 2, z_pivot / 2],
            pos=[x_pivot, 0, z_pivot / 2],
            contype=0,
            conaffinity=0,
            rgba=[0.3, 0.3, 0.3, 1],
        )

    def pivot_x(self, p: SeesawParams) -> float:
        return p.start_m + p.length_m / 2 * math.cos(math.radians(p.max_deg))

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        return {"max_x_m": float(tr["base_pos"][:, 0].max()) if len(tr) else float("nan")}

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The trotting rule (no fall, ends upright, mean forward speed >= min_speed_frac of the
        reference) and the trunk passes beyond the pivot, so the seesaw has tipped under it."""
        assert isinstance(p, SeesawParams)
        crossed = len(tr) > 0 and float(tr["base_pos"][:, 0].max()) > self.pivot_x(p)
        return crossed and LocomotionScenario.success(self, tr, p)


class PlankParams(FieldParams):
    n_planks: int = Field(16, ge=0, le=500, description="number of free planks")
    mass_kg: float = Field(2.5, gt=0, le=100, description="plank mass (kg)")
    size_m: tuple[float, float, float] = Field((1.2, 0.12, 0.02), description="plank size (m)")


class RoughPlanks(LocomotionScenario):
    """Free 2.5 kg planks of 1.2 x 0.12 x 0.02 m lying at random (fig. S14D); planks do not
    collide with each other (each lies on the floor), so crossings overlap."""

    Params = PlankParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, PlankParams)
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        half = [s / 2 for s in p.size_m]
        yaws = rng.uniform(-np.pi, np.pi, p.n_planks)
        reach = np.abs(np.cos(yaws)) * half[0] + np.abs(np.sin(yaws)) * half[1]
        xy = _field_xy(p, rng, p.n_planks, reach)
        for i in range(p.n_planks):
            b = spec.worldbody.add_body(
                name=f"plank{i}", pos=[*xy[i], half[2]], quat=_quat(0, 0, float(yaws[i]))
            )
            b.sleep = mujoco.mjtSleepPolicy.mjSLEEP_INIT
            b.add_freejoint()
            b.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=half,
                mass=p.mass_kg,
                rgba=[0.7, 0.55, 0.35, 1],
                **LOOSE,
            )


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
        k = int(round(t / env.period))
        k0 = int(round(p.at_s / env.period))
        k1 = k0 + int(round(p.duration_s / env.period))
        ids = state["ids"]
        if k0 <= k < k1:
            m.actuator_gainprm[ids] = 0.0
            m.actuator_biasprm[ids] = 0.0
        else:
            m.actuator_gainprm[ids] = state["gain"]
            m.actuator_biasprm[ids] = state["bias"]


class SlipperyParams(LocomotionParams):
    friction: float = Field(0.1, gt=0, le=2, description="floor sliding friction")
    allow_falls: bool = Field(True, description="a recovered fall still counts as success")


class Slippery(LocomotionScenario):
    """Floor friction 0.1 (fig. S4C); the floor has priority 1, so its friction governs."""

    Params = SlipperyParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SlipperyParams)
        floor = spec.geom("floor")
        floor.friction = [p.friction, floor.friction[1], floor.friction[2]]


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


# --- fall recovery, steering and targets -------------------------------------------------------
class FallPosesParams(ScenarioParams):
    pose: str = Field(
        "cycle", description="fall pose of fig. S26, or cycle (episode i: the i-th of nine)"
    )
    max_restore_s: float = Field(8.0, gt=0, description="posture restored within (s)")

    @field_validator("pose")
    @classmethod
    def _known_pose(cls, v: str) -> str:
        if v != "cycle" and v not in POSES:
            raise ValueError(f"'{v}' unknown; choose cycle or one of {', '.join(POSES)}")
        return v


class FallPoses(Scenario):
    """Fall recovery from each of the nine poses of fig. S26 (episode i: pose i mod 9)."""

    Params = FallPosesParams
    task = "fall-recovery"

    def reset_options(self, p, episode):  # type: ignore[no-untyped-def]
        assert isinstance(p, FallPosesParams)
        pose = FALL_POSES[episode % len(FALL_POSES)].name if p.pose == "cycle" else p.pose
        return {"pose": pose, "yaw": 0.0}

    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        return 0.0

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """Posture (tilt < 30 deg, height >= 80 % of 0.48 m) restored within max_restore_s
        (8 s) of the start, and upright for the whole last second."""
        assert isinstance(p, FallPosesParams)
        r = em.restore_time(tr, 0.0)
        return r is not None and r <= p.max_restore_s and em.ends_upright(tr)


class SteeringParams(ScenarioParams):
    episode_s: float = Field(12.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("stand", description="initial pose: gait or a fall pose of fig. S26")
    radius_m: float = Field(0.25, gt=0, le=3, description="target distance (m)")
    angle_deg: float = Field(90.0, gt=0, lt=180, description="target bearing change (deg)")
    switch_s: float = Field(6.0, gt=0, description="target moves to the right at (s)")
    max_heading_error_deg: float = Field(30.0, gt=0, le=180, description="success threshold")
    max_drift_m: float = Field(0.75, gt=0, description="max trunk displacement (m)")


class SteeringOnSpot(Scenario):
    """A target ``radius_m`` away at ``angle_deg`` to the left; at ``switch_s`` it jumps to
    ``angle_deg`` to the right of the heading the robot then has (fig. S4A, S6)."""

    Params = SteeringParams
    task = "target-following"
    tracks_target = True

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        a = math.radians(p.angle_deg)
        if env is None or t < p.switch_s - 1e-9:
            return p.radius_m * np.array([math.cos(a), math.sin(a)])
        if "right_goal" not in state:
            yaw = env.physics.yaw()
            state["right_heading"] = yaw - a
            base = env.physics.base_pos()[:2]
            state["right_goal"] = base + p.radius_m * np.array(
                [math.cos(yaw - a), math.sin(yaw - a)]
            )
        return state["right_goal"]

    def _phase_figures(self, tr: em.Trace, p: SteeringParams) -> dict[str, float]:
        t, yaw_rate = tr["time"], tr["yaw_rate"]
        out: dict[str, float] = {}
        last = 0.5
        for name, lo, hi in (("left", 0.0, p.switch_s), ("right", p.switch_s, p.episode_s)):
            rows = (t > lo + 1e-9) & (t <= hi + 1e-9)
            end = rows & (t > hi - last)
            out[f"yaw_rate_{name}_rad_s"] = float(yaw_rate[rows].mean()) if rows.any() else 0.0
            peak = yaw_rate[rows]
            out[f"peak_yaw_rate_{name}_rad_s"] = (
                float(peak[np.argmax(np.abs(peak))]) if rows.any() else 0.0
            )
            if name == "left":
                target = math.radians(p.angle_deg)
            else:
                sw = np.flatnonzero(t >= p.switch_s - 1e-9)
                yaw_sw = tr["rpy"][sw[0] - 1, 2] if len(sw) and sw[0] > 0 else 0.0
                target = yaw_sw - math.radians(p.angle_deg)
            err = np.abs(em.wrap_angle(tr["rpy"][end, 2] - target))
            out[f"heading_error_{name}_end_deg"] = (
                float(np.degrees(err.mean())) if end.any() else float("nan")
            )
        out["drift_m"] = (
            float(np.linalg.norm(tr["base_pos"][:, :2], axis=1).max()) if len(tr) else 0.0
        )
        return out

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        return self._phase_figures(tr, p)

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """At the end of each phase (mean over its last 0.5 s) the heading is within
        max_heading_error_deg (30 deg) of the target bearing (left: +angle_deg from the start;
        right: -angle_deg from the heading at the switch), no fall, and the trunk stays within
        max_drift_m (0.75 m) of its start."""
        assert isinstance(p, SteeringParams)
        f = self._phase_figures(tr, p)
        lim = p.max_heading_error_deg
        return bool(
            f["heading_error_left_end_deg"] < lim
            and f["heading_error_right_end_deg"] < lim
            and em.fall_count(tr) == 0
            and f["drift_m"] <= p.max_drift_m
        )


class TargetParams(ScenarioParams):
    episode_s: float = Field(40.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("prone", description="initial pose: gait or a fall pose of fig. S26")
    lead_m: float = Field(0.5, ge=0, le=6, description="target starts this far ahead (m)")
    speed_m_s: float = Field(0.25, ge=0, le=2, description="target speed along x (m/s)")
    straight_s: float = Field(7.0, ge=0, description="straight motion until (s)")
    amplitude_m: float = Field(1.0, ge=0, le=5, description="lateral sine amplitude (m)")
    period_s: float = Field(12.0, gt=0, le=100, description="lateral sine period (s)")
    settle_s: float = Field(10.0, ge=0, description="errors judged from this time on (s)")
    max_error_m: float = Field(1.0, gt=0, description="success: mean distance error below (m)")


class TargetFollowing(Scenario):
    """Note S3: the target moves straight along +x at constant speed for ``straight_s`` (7 s),
    then a lateral sine is superimposed until the end (40 s); the robot starts prone."""

    Params = TargetParams
    task = "target-following"
    tracks_target = True

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, TargetParams)
        y = 0.0
        if t > p.straight_s:
            y = p.amplitude_m * math.sin(2 * math.pi * (t - p.straight_s) / p.period_s)
        return np.array([p.lead_m + p.speed_m_s * t, y])

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, TargetParams)
        rows = tr["time"] >= p.settle_s
        err = em.distance_error(tr)[rows]
        return {"settled_distance_error_m": float(err.mean()) if len(err) else float("nan")}

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The mean distance to the target from settle_s (10 s) on is at most max_error_m
        (1 m), and the robot ends upright (last second)."""
        assert isinstance(p, TargetParams)
        e = self.extra_metrics(tr, p)["settled_distance_error_m"]
        return bool(np.isfinite(e) and e <= p.max_error_m and em.ends_upright(tr))


class VariableSpeedParams(ScenarioParams):
    episode_s: float = Field(20.0, gt=0, le=120, description="episode length (s)")
    speeds_m_s: list[float] = Field(
        [0.15, 0.3, 0.45, 0.2], min_length=1, description="target speed of each segment (m/s)"
    )
    segment_s: float = Field(5.0, gt=0, le=60, description="length of each speed segment (s)")
    lead_m: float = Field(0.5, ge=0, le=6, description="target starts this far ahead (m)")
    max_error_m: float = Field(1.0, gt=0, description="success: mean distance error below (m)")

    @field_validator("speeds_m_s")
    @classmethod
    def _speeds(cls, v: list[float]) -> list[float]:
        if any(not 0 <= s <= 2 for s in v):
            raise ValueError("every speed must lie in [0, 2] m/s")
        return v


class VariableSpeed(Scenario):
    """A target moving along +x whose speed changes every ``segment_s`` (fig. S5)."""

    Params = VariableSpeedParams
    task = "target-following"
    tracks_target = True

    def target_x(self, t: float, p: VariableSpeedParams) -> float:
        x, left = p.lead_m, t
        for s in p.speeds_m_s:
            dt = min(left, p.segment_s)
            x += s * dt
            left -= dt
            if left <= 0:
                return x
        return x + p.speeds_m_s[-1] * left

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, VariableSpeedParams)
        return np.array([self.target_x(t, p), 0.0])

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, VariableSpeedParams)
        out: dict[str, float] = {}
        t, v = tr["time"], tr["forward_speed"]
        for i, _ in enumerate(p.speeds_m_s):
            lo, hi = i * p.segment_s + 1.0, (i + 1) * p.segment_s  # 1 s to adapt
            rows = (t > lo) & (t <= hi)
            out[f"speed_segment{i}_m_s"] = float(v[rows].mean()) if rows.any() else float("nan")
        err = em.distance_error(tr)[t >= p.segment_s]
        out["settled_distance_error_m"] = float(err.mean()) if len(err) else float("nan")
        return out

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The mean distance to the target after the first segment is at most max_error_m
        (1 m), no fall, and the robot ends upright (last second)."""
        assert isinstance(p, VariableSpeedParams)
        e = self.extra_metrics(tr, p)["settled_distance_error_m"]
        return bool(
            np.isfinite(e) and e <= p.max_error_m and em.fall_count(tr) == 0 and em.ends_upright(tr)
        )


# ----------------------------------------------------------------------------------- registry
def _registry() -> dict[str, Scenario]:
    items: list[Scenario] = [
        LocomotionScenario("flat", "nominal trotting on flat ground"),
        FallPoses("fall-poses", "fall recovery from the nine poses of fig. S26"),
        SteeringOnSpot("steering-on-spot", "target to the left, then to the right (fig. S4A)"),
        TargetFollowing("target-following", "note S3: straight target, then sinusoidal (40 s)"),
        VariableSpeed("variable-speed", "target speed changes every 5 s (fig. S5)"),
        Gravel("gravel", "free cubes of 0.02, 0.035, 0.05 m (fig. S14A)"),
        InclinedSlabs("inclined-slabs", "0.4 x 0.4 x 0.2 m slabs, random orientations (S14B)"),
        Seesaw("seesaw", "seesaw tipping up to 10 deg (fig. S14C)"),
        RoughPlanks("rough-planks", "free 2.5 kg planks 1.2 x 0.12 x 0.02 m (fig. S14D)"),
        Mass("mass", "robot mass scaled (--set scale=1.4)"),
    ]
    for pct in (60, 70, 75, 125, 130, 140):
        items.append(
            Mass(f"mass-{pct}", f"robot mass {pct} % of 40 kg (fig. S15)", scale=pct / 100)
        )
    items += [
        MotorFailure("motor-failure-front", "front legs zero torque for 1 s (fig. S15C)"),
        MotorFailure(
            "motor-failure-rear", "rear legs zero torque for 1 s (fig. S15D)", legs="rear"
        ),
        Slippery("slippery", "floor friction 0.1 (fig. S4C)"),
        BoxImpact("box-impact", "20 kg box hits the trunk at 8 m/s (fig. S4D)"),
        Cliff("cliff", "trot off a 1 m drop (fig. S4E)"),
    ]
    return {s.name: s for s in items}


SCENARIOS: dict[str, Scenario] = _registry()
"""Every scenario by name (the CLI's choices)."""


def get_scenario(name: str) -> Scenario:
    """Look a scenario up; unknown names raise a one-line error listing the choices."""
    if name not in SCENARIOS:
        raise MelaError(
            f"--scenario: '{name}' unknown; choose all or one of {', '.join(SCENARIOS)}"
        )
    return SCENARIOS[name]


def select(name: str, overrides: Sequence[str] = ()) -> list[tuple[Scenario, ScenarioParams]]:
    """Scenarios and their params for ``--scenario NAME|all`` and ``--set`` overrides.

    With ``all``, each override applies to the scenarios that have that parameter; a key that
    no scenario has is an error.
    """
    if name != "all":
        s = get_scenario(name)
        return [(s, s.params(overrides))]
    keys = {o.split("=", 1)[0].strip().split(".")[0] for o in overrides}
    known = {k for s in SCENARIOS.values() for k in s.param_names()}
    for k in sorted(keys - known):
        raise MelaError(
            f"--set {k}: no scenario has this parameter; valid: {', '.join(sorted(known))}"
        )
    out = []
    for s in SCENARIOS.values():
        mine = [o for o in overrides if o.split("=", 1)[0].strip().split(".")[0] in s.param_names()]
        out.append((s, s.params(mine)))
    return out
