"""The scenario framework: the params models every scenario shares and :class:`Scenario`.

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

from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np
from pydantic import Field, ValidationError, field_validator

from melacli.config import StrictModel, apply_overrides
from melacli.env import robot
from melacli.env.config import MotorKind
from melacli.env.poses import POSES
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
    motor: MotorKind = Field(
        "peak", description="motor model: peak (the paper) or envelope (torque falls with speed)"
    )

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
            "motor": {"model": p.motor},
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
