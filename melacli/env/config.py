"""Environment configuration: control rates, filter, episode, gait and reward weights.

Defaults are the paper's (table S3-S6, note S2); per-task reward weights are table S4 and are
filled in by :func:`melacli.env.tasks.default_env_config`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from melacli.config import StrictModel

TaskName = Literal["fall-recovery", "trotting", "target-following"]


class RewardWeights(StrictModel):
    """Weight of each reward term (table S4); the weights of a task sum to 1, so r is in [0, 1]."""

    base_pose: float = Field(0.0, ge=0, description="base orientation: gravity in body vs [0,0,-1]")
    base_height: float = Field(0.0, ge=0, description="trunk height vs env.target_height")
    base_velocity: float = Field(0.0, ge=0, description="world base velocity vs the desired one")
    joint_torque: float = Field(0.0, ge=0, description="joint torque regularisation")
    joint_velocity: float = Field(0.0, ge=0, description="joint velocity regularisation")
    foot_contact: float = Field(0.0, ge=0, description="share of feet touching the ground")
    body_contact: float = Field(0.0, ge=0, description="1 unless a non-foot body touches ground")
    yaw_velocity: float = Field(0.0, ge=0, description="yaw rate vs 0")
    foot_clearance: float = Field(0.0, ge=0, description="swing and stance (table S3)")
    joint_reference: float = Field(0.0, ge=0, description="joint positions vs reference gait")
    contact_reference: float = Field(0.0, ge=0, description="foot contacts vs reference gait")
    foot_placement: float = Field(0.0, ge=0, description="mean foot position vs base position")
    heading: float = Field(0.0, ge=0, description="unit vector to the goal vs body x axis")
    goal_position: float = Field(0.0, ge=0, description="base position vs goal position")


class GaitConfig(StrictModel):
    """The reference diagonal trot (the maker's gait is not public; this one is ours)."""

    period_s: float = Field(0.6, gt=0.1, le=2.0, description="gait period T (s); 1.67 Hz")
    forward_speed: float = Field(0.3, ge=0.0, le=1.5, description="reference speed (m/s)")
    swing_height: float = Field(0.08, gt=0.0, le=0.2, description="foot apex height (m)")
    hip_pitch: float = Field(-0.8, description="nominal hip pitch of the stance (rad)")
    knee: float = Field(1.6, description="nominal knee angle of the stance (rad)")


class EnvConfig(StrictModel):
    """One locomotion environment."""

    task: TaskName = Field("fall-recovery", description="which task (reward, init, termination)")
    policy_hz: float = Field(25.0, gt=0, le=200, description="policy rate (Hz)")
    physics_dt: float = Field(0.001, gt=0, le=0.005, description="physics and PD step (s)")
    filter_cutoff_hz: float = Field(
        5.0, gt=0, description="Butterworth low-pass cut-off on references (Hz); 3 for hardware"
    )
    filter_enabled: bool = Field(True, description="apply the action filter")
    speed_limit: float = Field(13.0, gt=0, le=50, description="joint reference speed limit (rad/s)")
    episode_s: float = Field(10.0, gt=0, le=600, description="time limit of an episode (s)")
    target_height: float = Field(0.48, gt=0.1, le=0.8, description="desired trunk height (m)")
    goal_radius: float = Field(6.0, ge=0, le=50, description="goal drawn within this radius (m)")
    goal_speed: float = Field(0.3, ge=0, le=2, description="desired speed toward the goal (m/s)")
    goal_reached: float = Field(0.3, ge=0, description="within this distance speed target is 0 (m)")
    init_joint_noise: float = Field(
        0.05, ge=0, le=1, description="uniform joint noise at reset (rad)"
    )
    terminate_on_body_contact: bool = Field(True, description="end on non-foot ground contact")
    terminate_on_tilt: bool = Field(True, description="end when the body tilts past max_tilt_deg")
    max_tilt_deg: float = Field(90.0, gt=0, le=180, description="tilt threshold (deg)")
    gait: GaitConfig = Field(default_factory=GaitConfig)
    reward: RewardWeights = Field(default_factory=RewardWeights)
