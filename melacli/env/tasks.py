"""The task registry: what each task observes, rewards, how it starts and when it ends.

Tasks (paper: Materials and Methods, note S2, tables S4-S5):

- ``fall-recovery``: observes joint positions, gravity, angular velocity; rewards terms (i)-(vii);
  starts in one of the nine poses of fig. S26; ends only at the time limit.
- ``trotting``: observes everything but the goal; rewards terms (i)-(xii); starts from states of
  the reference trot; ends on non-foot ground contact, tilt over 90 deg, or the time limit.
- ``target-following``: observes everything; all 14 terms; starts from either set with a goal
  within 6 m (fig. S27); because it starts in fall poses too, the contact and tilt terminations
  are off by default (otherwise every fall-pose episode would end at its first step).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from melacli.env.config import EnvConfig, TaskName

TABLE_S4: dict[str, dict[str, float]] = {
    "trotting": {
        "base_pose": 0.071,
        "base_height": 0.036,
        "base_velocity": 0.178,
        "joint_torque": 0.018,
        "joint_velocity": 0.018,
        "foot_contact": 0.018,
        "body_contact": 0.018,
        "yaw_velocity": 0.071,
        "foot_clearance": 0.036,
        "joint_reference": 0.416,
        "contact_reference": 0.083,
        "foot_placement": 0.036,
    },
    "fall-recovery": {
        "base_pose": 0.333,
        "base_height": 0.333,
        "base_velocity": 0.067,
        "joint_torque": 0.067,
        "joint_velocity": 0.067,
        "foot_contact": 0.067,
        "body_contact": 0.067,
    },
    "target-following": {
        "base_pose": 0.100,
        "base_height": 0.100,
        "base_velocity": 0.071,
        "joint_torque": 0.020,
        "joint_velocity": 0.020,
        "foot_contact": 0.020,
        "body_contact": 0.020,
        "yaw_velocity": 0.020,
        "foot_clearance": 0.036,
        "joint_reference": 0.167,
        "contact_reference": 0.033,
        "foot_placement": 0.036,
        "heading": 0.143,
        "goal_position": 0.214,
    },
}
"""Reward weights of table S4 (the "MELA" column is target following)."""


@dataclass(frozen=True)
class TaskSpec:
    """Static description of a task."""

    name: TaskName
    env_id: str
    obs_fields: tuple[str, ...]
    init: str  # "fall", "gait" or "mixed"
    uses_gait: bool
    uses_goal: bool
    success: str
    defaults: dict[str, Any] = field(default_factory=dict)


TASKS: dict[str, TaskSpec] = {
    "fall-recovery": TaskSpec(
        name="fall-recovery",
        env_id="mela/FallRecovery-v0",
        obs_fields=("joint_pos", "gravity", "ang_vel"),
        init="fall",
        uses_gait=False,
        uses_goal=False,
        success="upright (tilt < 30 deg) at >= 80 % of the target height for the last second",
        defaults={
            "episode_s": 8.0,
            "terminate_on_body_contact": False,
            "terminate_on_tilt": False,
        },
    ),
    "trotting": TaskSpec(
        name="trotting",
        env_id="mela/Trotting-v0",
        obs_fields=("joint_pos", "gravity", "ang_vel", "lin_vel", "phase"),
        init="gait",
        uses_gait=True,
        uses_goal=False,
        success="no terminal fall and mean forward speed >= half the reference speed",
        defaults={"episode_s": 10.0},
    ),
    "target-following": TaskSpec(
        name="target-following",
        env_id="mela/TargetFollowing-v0",
        obs_fields=("joint_pos", "gravity", "ang_vel", "lin_vel", "phase", "goal"),
        init="mixed",
        uses_gait=True,
        uses_goal=True,
        success="ends within 0.5 m of the goal, upright",
        defaults={
            "episode_s": 20.0,
            "terminate_on_body_contact": False,
            "terminate_on_tilt": False,
        },
    ),
}


def observed_fields(task: str, trot_goal_m: float = 0.0) -> tuple[str, ...]:
    """The observation fields a ``task`` env leaves unmasked (every field for an unknown
    task): its own, plus the goal for trotting with a goal ahead (``env.trot_goal_m`` > 0)."""
    if task not in TASKS:
        from melacli.env.layout import FIELDS

        return tuple(FIELDS)
    spec = TASKS[task]
    fields = spec.obs_fields
    trotting = spec.uses_gait and not spec.uses_goal
    if trotting and trot_goal_m > 0 and "goal" not in fields:
        fields = (*fields, "goal")
    return fields


def get_task(name: str) -> TaskSpec:
    """Look up a task; unknown names raise a one-line error listing the choices."""
    from melacli.errors import MelaError

    if name not in TASKS:
        raise MelaError(f"task: '{name}' is not a task; choose one of {', '.join(TASKS)}")
    return TASKS[name]


def default_env_config_dict(task: str) -> dict[str, Any]:
    """The defaults of ``task`` as a plain dict (a base for presets and overrides)."""
    spec = get_task(task)
    return {"task": task, **spec.defaults, "reward": dict(TABLE_S4[task])}


def default_env_config(task: str) -> EnvConfig:
    """The paper's configuration of ``task``."""
    return EnvConfig.model_validate(default_env_config_dict(task))
