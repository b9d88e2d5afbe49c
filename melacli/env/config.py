"""Environment configuration: control rates, filter, episode, gait and reward weights.

Defaults are the paper's (table S3-S6, note S2); per-task reward weights are table S4 and are
filled in by :func:`melacli.env.tasks.default_env_config`.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, ValidationInfo, field_validator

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
    foot_stumble: float = Field(
        0.0,
        ge=0,
        description="share of feet not stumbling: a foot touching the world where the contact "
        "normal is more than env.stumble_deg from vertical (a step's face or edge); not in "
        "the paper (legged_gym's feet_stumble)",
    )
    foot_slip: float = Field(
        0.0,
        ge=0,
        description="phi of the horizontal velocities of the feet touching the ground, 0: feet "
        "that do not slide in stance (on ice, over a step's edge); not in the paper (IsaacLab's "
        "feet_slide)",
    )
    goal_hold: float = Field(
        0.0,
        ge=0,
        description="phi of the trunk's displacement from where it first came within "
        "env.goal_reached of the goal (relative to the goal; foot placement's width), 1 before "
        "that or once 0.3 m beyond reach: turning on the spot at a near goal without walking "
        "onto it or away; not in the paper",
    )


ActionMapping = Literal["stance-box", "joint-range"]
ContactTermination = Literal["non-foot", "trunk"]
TrotHeading = Literal["initial", "current"]
LinVelFrame = Literal["heading", "command"]


class ActionConfig(StrictModel):
    """What an action in [-1, 1]^12 means: ``q_ref = low + (a + 1) / 2 * (high - low)`` (rad).

    ``joint-range`` (default; the paper's ``a = q_bar * a_hat``): the authors' logged per-joint
    bounds, so a = 0 is mid-range (hip pitch -1.22, knee 1.75). ``stance-box``: a box of
    half-widths ``box_rad`` (hip roll, hip pitch, knee) around the nominal stance (hip pitch
    -0.8, knee 1.6), cut to the joint bounds, so a = 0 is the stance; the fall-recovery expert
    saturated at its bounds (0/9 stand-ups after 150k samples; see CHANGELOG). Every expert of
    one MELA policy must share one mapping.
    """

    mapping: ActionMapping = Field("joint-range", description="joint-range | stance-box")
    box_rad: tuple[float, float, float] = Field(
        (0.45, 0.9, 0.9),
        description="stance-box half-widths (hip roll, hip pitch, knee) in rad",
    )

    @field_validator("box_rad")
    @classmethod
    def _positive(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0.0 < x <= 3.2 for x in v):
            raise ValueError("each half-width must lie in (0, 3.2] rad")
        return v


class GaitConfig(StrictModel):
    """The reference diagonal trot (the maker's gait is not public; this one is ours)."""

    period_s: float = Field(0.6, gt=0.1, le=2.0, description="gait period T (s); 1.67 Hz")
    forward_speed: float = Field(
        0.3, ge=0.0, le=1.5, description="reference (desired) forward speed (m/s)"
    )
    stride_gain: float = Field(
        1.7,
        gt=0.0,
        le=4.0,
        description="feet sweep at stride_gain * forward_speed in stance; 1.7 makes the open-loop "
        "gait move at forward_speed on flat ground (1.0: 0.14 m/s at 0.3)",
    )
    swing_height: float = Field(0.08, gt=0.0, le=0.2, description="foot apex height (m)")
    heading_gain: float = Field(
        0.0,
        ge=0.0,
        le=20.0,
        description="the reference turns by differential stride, turn = -heading_gain * "
        "heading error (rad), cut at heading_turn_max: trotting back towards the desired "
        "heading, target following towards the goal (straight within goal_reached); 0 keeps "
        "the reference straight (the paper)",
    )
    heading_turn_max: float = Field(
        0.5, gt=0.0, le=1.5, description="largest turn of the heading-holding reference"
    )
    spin_rate: float = Field(
        0.0,
        ge=0.0,
        le=3.0,
        description="target following: within goal_reached of the goal the reference trots on "
        "the spot (forward stride 0) and turns towards it by sideways steps of this rate "
        "(rad/s) and differential stride spin_turn, both scaled by clip(bearing / spin_deg, "
        "-1, 1); 0: off (the paper)",
    )
    spin_turn: float = Field(
        0.5, ge=0.0, le=1.5, description="differential stride of the on-the-spot turn"
    )
    spin_stride: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="forward stride scale of the on-the-spot reference (0: none; the "
        "reference at stride 0 walks backwards, 0.08 m/s open loop with the quick gait, and "
        "0.14 trots in place, as gate_init.stop_stride)",
    )
    spin_deg: float = Field(
        35.0,
        gt=0.0,
        le=180.0,
        description="bearing (deg) from which the on-the-spot turn is at its full rate",
    )
    hip_pitch: float = Field(-0.8, description="nominal hip pitch of the stance (rad)")
    knee: float = Field(1.6, description="nominal knee angle of the stance (rad)")


MotorKind = Literal["peak", "envelope"]


class MotorConfig(StrictModel):
    """How much torque the joint motors give (:mod:`melacli.env.motor`)."""

    model: MotorKind = Field(
        "peak",
        description="peak: table S2's peak torque at any speed (the paper); envelope: torque "
        "falling with joint speed (rated 25/25/45 Nm at 13 rad/s, none left at 19 rad/s)",
    )
    update_ms: int = Field(
        5, ge=1, le=40, description="envelope: physics steps (1 ms) between clamp updates"
    )


Range = tuple[float, float]


def _check_range(v: Range, lo: float, hi: float, what: str) -> Range:
    if not (lo <= v[0] <= v[1] <= hi):
        raise ValueError(f"{what} range must satisfy {lo} <= low <= high <= {hi}; got {v}")
    return v


_RANGE_BOUNDS: dict[str, tuple[float, float]] = {
    "floor_friction": (0.01, 3.0),
    "mass_scale": (0.1, 3.0),
    "motor_strength": (0.1, 3.0),
    "kp_scale": (0.1, 3.0),
    "kd_scale": (0.1, 3.0),
    "com_shift_m": (0.0, 0.2),
    "push_force_n": (0.0, 2000.0),
    "push_duration_s": (0.0, 2.0),
    "push_interval_s": (0.1, 600.0),
}
"""The bounds each ``RandomizeConfig`` range must lie within."""


class RandomizeConfig(StrictModel):
    """Domain randomisation (:mod:`melacli.env.randomize`): drawn per episode from the env's
    seeded generator, pushes also within episodes. Off in the paper presets. Each range is
    ``[low, high]`` of a uniform draw; a range with low == high fixes the value."""

    enabled: bool = Field(False, description="randomise at all (the ranges below)")
    floor_friction: Range = Field((0.3, 1.2), description="floor sliding friction (1.0 nominal)")
    mass_scale: Range = Field((0.75, 1.3), description="every robot body's mass and inertia x")
    com_shift_m: Range = Field(
        (0.0, 0.03), description="trunk centre of mass moved this far (m), random direction"
    )
    motor_strength: Range = Field((0.85, 1.1), description="every torque limit x")
    kp_scale: Range = Field((0.85, 1.15), description="PD stiffness x (700 Nm/rad nominal)")
    kd_scale: Range = Field((0.7, 1.3), description="PD damping x (10 Nms/rad nominal)")
    obs_noise: float = Field(
        1.0,
        ge=0,
        le=10,
        description="observation noise x the per-field std (joint_pos 0.01 rad, gravity 0.02, "
        "ang_vel 0.1 rad/s, lin_vel 0.05 m/s, goal 0.02 m); 0 for none",
    )
    latency_prob: float = Field(
        0.5, ge=0, le=1, description="share of episodes whose actions act one policy step late"
    )
    push_force_n: Range = Field((0.0, 250.0), description="push force on the trunk (N)")
    push_duration_s: Range = Field((0.08, 0.2), description="push duration (s)")
    push_interval_s: Range = Field(
        (2.0, 5.0), description="time from one push to the next (s; the first after one draw)"
    )

    @field_validator(*_RANGE_BOUNDS)
    @classmethod
    def _in_bounds(cls, v: Range, info: ValidationInfo) -> Range:
        lo, hi = _RANGE_BOUNDS[str(info.field_name)]
        return _check_range(v, lo, hi, str(info.field_name))


_TERRAIN_BOUNDS: dict[str, tuple[float, float]] = {
    "top_m": (0.0, 1.0),
    "ramp_deg": (0.0, 45.0),
    "ramp_edge_m": (0.0, 0.5),
    "slope_deg": (0.0, 30.0),
    "slope_start_m": (0.5, 10.0),
    "slope_edge_m": (0.0, 0.5),
    "slope_goal_m": (0.0, 10.0),
}


class TerrainConfig(StrictModel):
    """Uneven ground in training (:mod:`melacli.env.terrain`): static boxes (slabs, steps and
    ramps) placed at random around the start each episode from the env's seeded generator.
    Off in every paper preset (the paper trains on a flat floor only)."""

    enabled: bool = Field(False, description="place boxes on the floor at all")
    n_boxes: int = Field(24, ge=1, le=200, description="boxes in the model (placed or parked)")
    sizes_m: list[tuple[float, float, float]] = Field(
        [(0.4, 0.4, 0.2), (1.0, 0.6, 0.2), (0.6, 0.3, 0.2), (2.0, 1.0, 0.2)],
        min_length=1,
        description="box sizes (x, y, z; m), cycled over the boxes when the model is built: "
        "slabs, steps, planks and long ramps",
    )
    share: float = Field(
        0.75, ge=0, le=1, description="share of episodes with boxes (the rest: flat floor)"
    )
    field_m: float = Field(
        3.0, gt=0, le=20, description="boxes lie within +- this of the start along x and y (m)"
    )
    clear_m: float = Field(
        0.7, ge=0, le=5, description="no part of a box within this distance of the start (m)"
    )
    top_m: Range = Field((0.02, 0.12), description="height of a box's highest point (m)")
    max_tilt_deg: float = Field(15.0, ge=0, le=45, description="max roll and pitch of a box (deg)")
    ramp_share: float = Field(
        0.0,
        ge=0,
        le=1,
        description="share of the placed boxes laid as ramps instead: pitched along their "
        "length (x) by ramp_deg with no roll, the low edge of the top face ramp_edge_m above "
        "the floor, so the highest point is edge + length * sin(angle) (top_m and "
        "max_tilt_deg do not apply to them); the seesaw's plank: 10 deg, a 4.9 cm edge",
    )
    ramp_deg: Range = Field((5.0, 12.0), description="ramp inclination range (deg)")
    ramp_edge_m: Range = Field(
        (0.0, 0.05), description="height of a ramp's low edge above the floor (m)"
    )
    slope_share: float = Field(
        0.0,
        ge=0,
        le=1,
        description="share of episodes with a slope: one large box (slope_size_m) laid as a "
        "hillside that rises from a line slope_start_m from the start, at a random heading, "
        "by slope_deg, its low edge slope_edge_m above the floor (the seesaw's plank: 10 deg, "
        "a 4.9 cm edge); independent of share; 0 adds no box to the model",
    )
    slope_deg: Range = Field((5.0, 12.0), description="slope inclination range (deg)")
    slope_start_m: Range = Field(
        (0.6, 2.0), description="distance of the slope's foot from the start (m)"
    )
    slope_edge_m: Range = Field(
        (0.0, 0.05), description="height of the slope's low edge above the floor (m)"
    )
    slope_goal_share: float = Field(
        0.0,
        ge=0,
        le=1,
        description="target following: share of the episodes with a slope whose goal is put "
        "up the slope, slope_goal_m past its foot straight along its heading, instead of "
        "anywhere within goal_radius (where few goals lie uphill past the edge); 0: none",
    )
    slope_goal_m: Range = Field(
        (0.5, 3.0), description="how far past the slope's foot those goals lie (m, horizontal)"
    )
    slope_size_m: tuple[float, float, float] = Field(
        (10.0, 14.0, 0.4),
        description="the slope box (up the slope, across, thick; m): long and wide enough that "
        "goals within 6 m rarely reach its far end or sides",
    )
    heights: Literal["ground", "floor"] = Field(
        "ground",
        description="the rewards' trunk and foot heights measured from the ground under each "
        "(box tops or the floor) or from the floor plane z = 0 (climbing a box then looks "
        "like standing too high)",
    )

    @field_validator(*_TERRAIN_BOUNDS)
    @classmethod
    def _in_bounds(cls, v: Range, info: ValidationInfo) -> Range:
        lo, hi = _TERRAIN_BOUNDS[str(info.field_name)]
        return _check_range(v, lo, hi, str(info.field_name))

    @field_validator("sizes_m")
    @classmethod
    def _sizes(cls, v: list[tuple[float, float, float]]) -> list[tuple[float, float, float]]:
        for s in v:
            if not all(0.01 <= x <= 5.0 for x in s):
                raise ValueError(f"every box size must lie in [0.01, 5] m; got {list(s)}")
        return v

    @field_validator("slope_size_m")
    @classmethod
    def _slope_size(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(0.05 <= x <= 50.0 for x in v):
            raise ValueError(f"every side must lie in [0.05, 50] m; got {list(v)}")
        return v

    @property
    def total_boxes(self) -> int:
        """Boxes in the model: ``n_boxes``, plus the slope's when ``slope_share`` > 0."""
        return self.n_boxes + (1 if self.slope_share > 0 else 0)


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
    stumble_deg: float = Field(
        60.0,
        gt=0.0,
        lt=90.0,
        description="the foot_stumble term: a foot contact whose normal is more than this "
        "from vertical is a stumble (deg); a 25 deg slope is not, a box's side is",
    )
    goal_radius: float = Field(6.0, ge=0, le=50, description="goal drawn within this radius (m)")
    goal_near_share: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="share of target-following episodes whose goal is drawn goal_near_m away "
        "at any bearing instead (turning on the spot towards a near goal, as steering-on-spot "
        "asks); 0: none (the paper)",
    )
    goal_near_m: Range = Field((0.15, 0.3), description="distance range of those near goals (m)")
    goal_near_stand: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="share of the target-following episodes that would start trotting with a "
        "goal within goal_near_m's upper bound that start standing still in the nominal pose "
        "instead (steering-on-spot's start); 0: none (the paper's trot starts)",
    )
    goal_near_switch: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="share of the target-following episodes with a fixed goal within "
        "goal_near_m's upper bound whose goal then moves once, at a time drawn in "
        "goal_near_switch_s, to a new point goal_near_m from the trunk at any bearing from its "
        "heading (steering-on-spot's second turn); 0: none (the paper)",
    )
    goal_near_switch_s: Range = Field(
        (3.0, 7.0), description="time range of that goal switch (s from the start)"
    )
    goal_obs_max_m: float = Field(
        0.0,
        ge=0.0,
        le=50.0,
        description="observe a goal farther than this (m) as one this far in its direction "
        "(a carrot: the desired velocity is the same at any distance beyond goal_reached); "
        "0: the goal as it is (the paper)",
    )
    trot_heading: TrotHeading = Field(
        "initial",
        description="trotting's desired world velocity points along the heading at reset "
        "(initial: turning away costs velocity reward) or the current heading (current)",
    )
    trot_goal_m: float = Field(
        0.0,
        ge=0.0,
        le=20.0,
        description="trotting: a goal this far ahead along the desired heading (m), observed "
        "(the goal field unmasked) so the expert sees its heading error as the goal's bearing; "
        "0: no goal (the paper)",
    )
    trot_heading_error_deg: float = Field(
        0.0,
        ge=0.0,
        le=90.0,
        description="trotting: the desired heading at reset is drawn within +- this of the "
        "trunk's (deg), so training sees heading errors to correct; 0: the trunk's (the paper)",
    )
    lin_vel_frame: LinVelFrame = Field(
        "heading",
        description="frame of the observed base velocity: heading (the paper: R_z(yaw)^T v, "
        "blind to the heading) or command (rotated by the desired velocity's direction, so a "
        "heading error shows as sideways velocity; the heading frame where none is desired)",
    )
    goal_speed: float = Field(0.3, ge=0, le=2, description="desired speed toward the goal (m/s)")
    goal_reached: float = Field(
        0.3, ge=0, description="within this distance the desired velocity is the goal's own (m)"
    )
    goal_position_radius: float = Field(
        0.0,
        ge=0.0,
        le=5.0,
        description="the goal_position term scores the distance beyond this radius (m): 1 "
        "anywhere within it, so a robot at a near goal gains nothing by walking onto it "
        "(where the goal has no bearing to turn to); 0: the distance itself (the paper)",
    )
    yaw_rate_gain: float = Field(
        0.0,
        ge=0.0,
        le=20.0,
        description="target following: the yaw-velocity term tracks a desired yaw rate "
        "clip(-yaw_rate_gain * bearing error (rad), -yaw_rate_max, yaw_rate_max) (rad/s) "
        "towards the goal, near goals included (none within 0.05 m), instead of 0 (the paper); "
        "0: off (the paper)",
    )
    yaw_rate_max: float = Field(
        1.5, gt=0.0, le=5.0, description="largest desired yaw rate of yaw_rate_gain (rad/s)"
    )
    yaw_rate_alpha: float = Field(
        -7.47,
        lt=0.0,
        ge=-100.0,
        description="width alpha of the yaw-velocity term exp(alpha * (target - yaw rate)^2) "
        "(1/(rad/s)^2; table S3: -7.47, which gives under 0.03 of the term 0.7 rad/s from its "
        "target; -1: 0.61 there)",
    )
    goal_motion: Range = Field(
        (0.0, 0.0),
        description="speed range of a moving goal in training (m/s): each episode draws a speed "
        "and a direction and the goal moves at that constant velocity; (0, 0) keeps the goal "
        "fixed (the paper, fig. S27). A moving goal adds its velocity to the desired one",
    )
    init_joint_noise: float = Field(
        0.05, ge=0, le=1, description="uniform joint noise at reset (rad)"
    )
    terminate_on_body_contact: bool = Field(True, description="end on non-foot ground contact")
    termination_contact: ContactTermination = Field(
        "non-foot",
        description="which ground contact ends an episode: trunk (the trunk geom) or non-foot "
        "(any geom but the feet: note S2 read literally)",
    )
    terminate_on_tilt: bool = Field(True, description="end when the body tilts past max_tilt_deg")
    max_tilt_deg: float = Field(90.0, gt=0, le=180, description="tilt threshold (deg)")
    action: ActionConfig = Field(default_factory=ActionConfig)
    motor: MotorConfig = Field(default_factory=MotorConfig)
    randomize: RandomizeConfig = Field(default_factory=RandomizeConfig)
    terrain: TerrainConfig = Field(default_factory=TerrainConfig)
    gait: GaitConfig = Field(default_factory=GaitConfig)
    reward: RewardWeights = Field(default_factory=RewardWeights)

    @field_validator("goal_motion")
    @classmethod
    def _goal_motion(cls, v: Range) -> Range:
        return _check_range(v, 0.0, 2.0, "goal_motion")

    @field_validator("goal_near_m")
    @classmethod
    def _goal_near(cls, v: Range) -> Range:
        return _check_range(v, 0.0, 50.0, "goal_near_m")


def upgrade_env_dict(env: dict[str, Any]) -> dict[str, Any]:
    """A stored env config with the keys it lacks set to what they meant before they existed:
    the full joint-range action mapping, termination on any non-foot contact, and feet that
    sweep at the reference speed (stride_gain 1). Returns a new dict."""
    out = dict(env)
    out.setdefault("action", {"mapping": "joint-range"})
    out.setdefault("termination_contact", "non-foot")
    out.setdefault("trot_heading", "current")
    gait = dict(out.get("gait") or {})
    gait.setdefault("stride_gain", 1.0)
    out["gait"] = gait
    return out
