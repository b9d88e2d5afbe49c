"""The gymnasium environment shared by the three tasks.

Timing: one ``step`` is one policy period (1 / policy_hz = 40 ms), i.e. ``n_substeps`` = 40 physics
steps of 1 ms inside a single ``mj_step(m, d, nstep)`` call; the PD servo and the reference
interpolation run inside MuJoCo at the physics rate.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from melacli.config import deep_merge
from melacli.env import goals, layout, poses, robot, steering
from melacli.env import rewards as R
from melacli.env.config import EnvConfig, TerrainConfig
from melacli.env.control import ActionFilter, ActionMap, reference_rate
from melacli.env.gait import ReferenceGait
from melacli.env.motor import MotorModel
from melacli.env.physics import Physics, quat_to_mat, rot_z, yaw_of
from melacli.env.randomize import Randomizer
from melacli.env.tasks import default_env_config_dict, get_task, observed_fields
from melacli.env.terrain import Terrain, add_boxes


def load_model(path: str | None = None, terrain: TerrainConfig | None = None) -> mujoco.MjModel:
    """Compile the Jueying scene (or another MJCF at ``path``), with the training terrain's
    boxes (:func:`melacli.env.terrain.add_boxes`) when ``terrain`` is given and enabled."""
    file = str(path or robot.scene_path())
    if terrain is None or not terrain.enabled:
        return mujoco.MjModel.from_xml_path(file)
    spec = mujoco.MjSpec.from_file(file)
    add_boxes(spec, terrain)
    return spec.compile()


def make_config(task: str, config: EnvConfig | dict[str, Any] | None) -> EnvConfig:
    """Resolve a config: the task's defaults, then ``config`` (a dict of overrides or a model)."""
    if isinstance(config, EnvConfig):
        return config
    data = deep_merge(default_env_config_dict(task), dict(config or {}))
    data["task"] = task
    return EnvConfig.model_validate(data)


_ZERO3 = np.zeros(3)
_ZERO4 = np.zeros(4)
_ZERO42 = np.zeros((4, 2))


class LocomotionEnv(gym.Env):
    """Jueying on MuJoCo for one task of ``melacli.env.tasks.TASKS``.

    Observation: float32 (25,) in the layout of :mod:`melacli.env.layout`, with the fields the task
    does not use set to 0. Action: float32 (12,) in [-1, 1], mapped to joint references by
    ``self.action_map`` (:class:`melacli.env.control.ActionMap` of ``env.action``). Reward: in
    [0, 1], the table S4 weighted sum of the table S3 terms, each term in ``info["reward_terms"]``.

    This per-env ``step`` is the reference implementation: :class:`melacli.env.vector.VectorEnv`
    computes the same step for many envs at once (:mod:`melacli.env.batch`), tested against it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        task: str = "fall-recovery",
        config: EnvConfig | dict[str, Any] | None = None,
        render_mode: str | None = None,
        model: mujoco.MjModel | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        self.spec_task = get_task(task)
        self.cfg = make_config(task, config)
        self.model = model if model is not None else load_model(terrain=self.cfg.terrain)
        self.model.opt.timestep = self.cfg.physics_dt
        self.physics = Physics(self.model)
        self.period = 1.0 / self.cfg.policy_hz
        self.n_substeps = int(round(self.period / self.cfg.physics_dt))
        self.max_steps = int(round(self.cfg.episode_s * self.cfg.policy_hz))
        self.filter = ActionFilter(self.cfg.filter_cutoff_hz, self.cfg.policy_hz)
        self.gait = ReferenceGait(self.cfg.gait)
        self._trotting = self.spec_task.uses_gait and not self.spec_task.uses_goal
        self.trot_goal_m = 0.0
        """Trotting's goal ahead along the desired heading (m; ``env.trot_goal_m``), 0: none."""
        self.set_trot_goal(self.cfg.trot_goal_m)
        self.mask = layout.mask_for(observed_fields(self.spec_task.name, self.trot_goal_m))
        self._heading_gain = float(self.cfg.gait.heading_gain) if self.spec_task.uses_gait else 0.0
        self._heading_turn_max = float(self.cfg.gait.heading_turn_max)
        self._spin_rate = float(self.cfg.gait.spin_rate) if self.spec_task.uses_goal else 0.0
        self._yaw_rate_gain = float(self.cfg.yaw_rate_gain) if self.spec_task.uses_goal else 0.0
        self.weights = {k: v for k, v in self.cfg.reward.model_dump().items() if v != 0.0}
        self._stumble_cos = math.cos(math.radians(self.cfg.stumble_deg))
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (layout.OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (layout.ACT_DIM,), np.float32)
        self.render_mode = render_mode
        self._width, self._height = width, height
        self._renderer: mujoco.Renderer | None = None
        self._acts = self.physics.idx.actuators
        # the actuators are usually 0..11 in joint order: then plain slices replace fancy indexing
        n_act = len(self._acts)
        self._act_index: slice | np.ndarray = (
            slice(0, n_act) if np.array_equal(self._acts, np.arange(n_act)) else self._acts
        )
        self.set_action_map(ActionMap.from_config(self.cfg.action))
        idx = self.physics.idx
        self.motor = MotorModel(self.model, self._acts, idx.qvel_joints, self.cfg.motor)
        """How much torque the servo may give (``env.motor``): :mod:`melacli.env.motor`."""
        self.randomizer = (
            Randomizer(
                self.model, self._acts, idx.trunk, self.motor, self.cfg.randomize, self.period
            )
            if self.cfg.randomize.enabled
            else None
        )
        """Domain randomisation (``env.randomize``), None when off: :mod:`melacli.env.randomize`."""
        self.terrain = Terrain(self.model, self.cfg.terrain) if self.cfg.terrain.enabled else None
        """The training terrain (``env.terrain``), None when off: :mod:`melacli.env.terrain`."""
        self._ground_heights = self.terrain is not None and self.cfg.terrain.heights == "ground"
        """Whether the rewards measure heights from the ground under the robot (the boxes)."""
        self.randomization = np.zeros(0)
        """This episode's randomisation draws (``melacli.env.randomize.DRAW_NAMES``)."""
        self._rate_limit = float(self.cfg.speed_limit)
        self._filter_on = bool(self.cfg.filter_enabled)
        self._tilt_limit = float(np.deg2rad(self.cfg.max_tilt_deg))
        self._end_on_contact = bool(self.cfg.terminate_on_body_contact)
        self._end_on_trunk_only = self.cfg.termination_contact == "trunk"
        self._end_on_tilt = bool(self.cfg.terminate_on_tilt)
        self.t = 0.0
        self.steps = 0
        self.phase0 = 0.0
        self.yaw0 = 0.0
        self._trot_initial_heading = self.cfg.trot_heading == "initial"
        self.set_lin_vel_frame(self.cfg.lin_vel_frame)
        self.set_goal_obs_max(self.cfg.goal_obs_max_m)
        self.goal = np.zeros(2)
        self.goal_vel = np.zeros(2)
        """(2,) the goal's world velocity this episode (m/s; ``env.goal_motion``, else 0)."""
        self._holds = "goal_hold" in self.weights and self.spec_task.uses_goal
        self.hold_offset = np.full(2, np.nan)
        """The goal_hold anchor (m, trunk minus goal), NaN while not held (goals.update_hold)."""
        self._goal_moves = self.spec_task.uses_goal and self.cfg.goal_motion[1] > 0
        self.goal_switch = np.full(3, np.nan)
        """``env.goal_near_switch``: (steps to go, distance m, bearing rad from the heading) of
        this episode's goal switch, NaN when it has none or it happened."""
        self.init_pose = ""
        self._bad_qacc = 0

    def set_action_map(self, amap: ActionMap) -> None:
        """Read actions through ``amap`` from now on (e.g. a policy trained with another
        mapping than this env's config)."""
        self.action_map = amap
        self._ref_mid = amap.mid
        self._ref_half = amap.half

    def set_lin_vel_frame(self, frame: str) -> None:
        """Observe the base velocity in ``frame`` from now on (``env.lin_vel_frame``; e.g. the
        frame a policy was trained with)."""
        self.lin_vel_frame = frame
        self._command_frame = frame == "command"

    def set_goal_obs_max(self, distance_m: float) -> None:
        """Observe a goal farther than ``distance_m`` as one that far in its direction from now
        on (``env.goal_obs_max_m``; e.g. what a policy is deployed with); 0: as it is."""
        self.goal_obs_max_m = float(distance_m)

    def set_trot_goal(self, distance_m: float) -> None:
        """Trotting only: place the goal ``distance_m`` ahead along the desired heading from
        now on, every step (``env.trot_goal_m``; e.g. what a policy was trained with); 0: the
        goal stays at the start (none)."""
        self.trot_goal_m = float(distance_m) if self._trotting else 0.0

    def _place_trot_goal(self) -> None:
        """The trotting goal: ``trot_goal_m`` ahead of the base along the desired heading."""
        h = self.yaw0 if self._trot_initial_heading else self.physics.yaw()
        self.goal = goals.ahead(self.physics.base_pos(), h, self.trot_goal_m)

    def heading_error(self) -> float:
        """The trunk's yaw minus the desired heading (rad, wrapped to [-pi, pi]): trotting's
        desired heading; in target following the bearing of the goal, and 0 within
        ``env.goal_reached`` of it (where the desired velocity is the goal's own)."""
        if self.spec_task.uses_goal:
            err, d2 = self._goal_bearing_error()
            return 0.0 if d2 <= self.cfg.goal_reached**2 else err
        return float(steering.wrap(self.physics.yaw() - self.yaw0))

    def reference_turn(self) -> float:
        """The differential-stride turn of the heading-holding reference (``env.gait.
        heading_gain``): :func:`melacli.env.steering.heading_turn` of :meth:`heading_error`;
        0 when off (and always in fall recovery, which has no reference gait)."""
        if not self._heading_gain:
            return 0.0
        return float(
            steering.heading_turn(self.heading_error(), self._heading_gain, self._heading_turn_max)
        )

    def reference_steer(self) -> tuple[float, float, float]:
        """(stride, turn, spin) of the reference trot now (``ReferenceGait.joint_reference``'s
        arguments): with ``env.gait.spin_rate`` in target following, on the spot near the goal
        (:func:`melacli.env.steering.spin_steer`); otherwise a full stride turning by
        :meth:`reference_turn`."""
        if self._spin_rate:
            err, d2 = self._goal_bearing_error()
            g = self.cfg.gait
            out = steering.spin_steer(err, d2, self.cfg.goal_reached, g, self.reference_turn())
            return float(out[0]), float(out[1]), float(out[2])
        return 1.0, self.reference_turn(), 0.0

    def _goal_bearing_error(self) -> tuple[float, float]:
        """(the trunk's yaw minus the goal's bearing (rad, wrapped), the squared distance to
        the goal (m^2)): :func:`melacli.env.steering.bearing_error`."""
        err, d2 = steering.bearing_error(self.physics.yaw(), self.physics.base_pos()[:2], self.goal)
        return float(err), float(d2)

    def desired_yaw_rate(self) -> float:
        """The yaw-velocity term's target (rad/s, world z): with ``env.yaw_rate_gain`` in
        target following :func:`melacli.env.steering.yaw_rate_target`, turning towards the
        goal at any distance; otherwise 0 (the paper: the term penalises any yaw rate)."""
        if not self._yaw_rate_gain:
            return 0.0
        err, d2 = self._goal_bearing_error()
        return float(steering.yaw_rate_target(err, d2, self._yaw_rate_gain, self.cfg.yaw_rate_max))

    def _velocity_frame_yaw(self, yaw: float) -> float:
        """Yaw (rad) of the frame the base velocity is observed in: the desired velocity's
        direction in the command frame (when one is desired), else the trunk's ``yaw``."""
        if self._command_frame:
            v = self.desired_velocity()
            if v[0] * v[0] + v[1] * v[1] > 1e-12:
                return math.atan2(float(v[1]), float(v[0]))
        return yaw

    # --- episode ----------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode by reference-state initialisation (note S2).

        options: ``pose`` (a name of ``melacli.env.poses.POSES`` or "gait"), ``yaw`` (rad),
        ``phase`` (gait phase in [0, 1)), ``goal`` ((x, y) in the world, m).
        """
        super().reset(seed=seed)
        opts = options or {}
        rng = self.np_random
        m, d = self.model, self.physics.data
        mujoco.mj_resetData(m, d)
        if self.randomizer is not None:
            self.randomization = self.randomizer.reset(rng)
        if self.terrain is not None:
            self.terrain.reset(d, rng)
        init = self.spec_task.init
        mode = opts.get("pose")
        if mode is None:
            if init == "mixed":
                mode = "gait" if rng.random() < 0.5 else "fall"
            else:
                mode = init
            if mode == "fall":
                mode = poses.FALL_POSES[int(rng.integers(len(poses.FALL_POSES)))].name
        yaw = float(opts.get("yaw", rng.uniform(-np.pi, np.pi)))
        self.yaw0 = yaw
        if self._trotting and self.cfg.trot_heading_error_deg > 0:
            e = math.radians(self.cfg.trot_heading_error_deg)
            self.yaw0 = yaw + float(rng.uniform(-e, e))
        noise = self.cfg.init_joint_noise
        self.phase0 = float(opts.get("phase", rng.random()))
        if mode == "gait":
            q = self.gait.joint_reference(self.phase0) + rng.uniform(-noise, noise, 12)
            poses.place(self.physics, q, 0.0, 0.0, yaw)
            v = self.cfg.gait.forward_speed
            a = self.physics.idx.root_qvel
            d.qvel[a : a + 2] = rot_z(yaw) @ np.array([v, 0.0])
            d.qvel[self.physics.idx.qvel_joints] = self.gait.joint_velocity(self.phase0)
            self._settle()
        else:
            if mode not in poses.POSES:
                from melacli.errors import MelaError

                raise MelaError(
                    f"pose: '{mode}' unknown; choose gait or one of {', '.join(poses.POSES)}"
                )
            self._place_pose(poses.POSES[mode], yaw, rng)
        self.init_pose = mode
        if "goal" in opts:
            self.goal = np.asarray(opts["goal"], dtype=np.float64)
        elif self.spec_task.uses_goal:
            self.goal = goals.draw_goal(self.cfg, self.terrain, self.physics.base_pos()[:2], rng)
            if (
                mode == "gait"
                and opts.get("pose") is None
                and self._near_draw(self.cfg.goal_near_stand, rng)
            ):
                self._place_pose(poses.NOMINAL, yaw, rng)
                mode = self.init_pose = poses.NOMINAL.name
        elif self.trot_goal_m > 0:
            self._place_trot_goal()
        else:
            self.goal = self.physics.base_pos()[:2].copy()
        self.goal_vel = np.zeros(2)
        if self._goal_moves and "goal" not in opts:  # scenarios move their goals themselves
            self.goal_vel = goals.draw_goal_velocity(self.cfg, rng)
        self.goal_switch = np.full(3, np.nan)
        if (
            "goal" not in opts
            and not self._goal_moves
            and self._near_draw(self.cfg.goal_near_switch, rng)
        ):
            lo, hi = self.cfg.goal_near_switch_s
            self.goal_switch[:] = (
                max(1, round(rng.uniform(lo, hi) * self.cfg.policy_hz)),
                rng.uniform(*self.cfg.goal_near_m),
                rng.uniform(-np.pi, np.pi),
            )
        self.t = 0.0
        self.steps = 0
        self._bad_qacc = self.physics.instability_count()
        self.hold_offset = np.full(2, np.nan)
        self.update_hold()
        info = {"pose": mode, "goal": self.goal.copy()}
        if self.randomizer is not None:
            info["randomization"] = self.randomization.copy()
        return self._observation(), info

    def _place_pose(self, pose: poses.Pose, yaw: float, rng: np.random.Generator) -> None:
        """Place the robot at rest in ``pose`` facing ``yaw`` (rad), its joints perturbed by up
        to ``env.init_joint_noise`` (rad, drawn from ``rng``), and reset the action filter to
        the joints' reference."""
        noise = self.cfg.init_joint_noise
        q = pose.joints + rng.uniform(-noise, noise, 12)
        poses.place(self.physics, q, pose.roll, pose.pitch, yaw)
        self._settle()

    def _settle(self) -> None:
        """After placing the robot: recompute the derived state (``mj_forward``) and reset the
        action filter to the joints' reference."""
        mujoco.mj_forward(self.model, self.physics.data)
        self.filter.reset(self.physics.joint_reference())

    def _near_draw(self, share: float, rng: np.random.Generator) -> bool:
        """Whether this episode gets an option for near goals (``env.goal_near_stand``: a
        start standing still; ``env.goal_near_switch``: one goal switch): only when the goal is
        within ``goal_near_m``'s upper bound of the trunk (target following), in ``share`` of
        those episodes; no draw when the share is 0, so the paper's seeds stay."""
        if share <= 0 or not self.spec_task.uses_goal:
            return False
        gap = self.goal - self.physics.base_pos()[:2]
        if float(gap @ gap) > self.cfg.goal_near_m[1] ** 2:
            return False
        return bool(rng.random() < share)

    @property
    def phase(self) -> float:
        """Gait phase in [0, 1)."""
        return float((self.phase0 + self.t / self.gait.period) % 1.0)

    def advance_goal(self) -> None:
        """Move a moving goal (``env.goal_motion``) by one policy period; fixed goals stay;
        then advance the goal_hold anchor. Both env paths call it once a step, after the
        physics."""
        if self._goal_moves:
            self.goal = self.goal + self.goal_vel * self.period
        elif self.trot_goal_m > 0:
            self._place_trot_goal()
        elif self.goal_switch[0] > 0:
            self.goal_switch[0] -= 1
            if self.goal_switch[0] == 0:
                _, r, bearing = self.goal_switch
                self.goal = goals.ahead(
                    self.physics.base_pos()[:2], self.physics.yaw() + bearing, r
                )
                self.goal_switch[:] = np.nan
        self.update_hold()

    def update_hold(self) -> None:
        """Advance the goal_hold anchor (``env.reward.goal_hold``; nothing when it is 0)."""
        if self._holds:
            goals.update_hold(
                self.hold_offset, self.physics.base_pos()[:2], self.goal, self.cfg.goal_reached
            )

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        rz = self.randomizer
        if rz is not None:
            a = rz.delay(a)
        ref = self._ref_mid + a * self._ref_half  # = self.action_map.to_reference(a)
        target = self.filter(ref) if self._filter_on else ref
        d = self.physics.data
        ia = self._act_index
        d.ctrl[ia] = reference_rate(target, d.act[ia], self.period, self._rate_limit)
        if rz is not None:
            rz.push(d, self.t)
        self.motor.advance(d, self.n_substeps)
        self.t += self.period
        self.steps += 1
        self.advance_goal()
        truncated = self.steps >= self.max_steps
        if not self.physics.is_finite() or self.physics.instability_count() > self._bad_qacc:
            info = {"diverged": True, "reward_terms": {}, "time": self.t}
            obs = np.zeros(layout.OBS_DIM, dtype=np.float32)
            return obs, 0.0, True, False, info
        feet, body, trunk = self.physics.contacts_with_trunk()
        inputs = self._reward_inputs(feet, body)
        reward, terms = R.compute(inputs, self.weights)
        terminated = self._end_on_contact and (trunk if self._end_on_trunk_only else body)
        if self._end_on_tilt and not terminated and self.physics.tilt() > self._tilt_limit:
            terminated = True
        info = {
            "diverged": False,
            "reward_terms": terms,
            "foot_contacts": feet,
            "body_contact": body,
            "time": self.t,
            "reference": target,
        }
        return self._observation(), reward, terminated, truncated and not terminated, info

    # --- observation and reward ---------------------------------------------------------------
    def _observation(self) -> np.ndarray:
        p = self.physics
        d = p.data
        obs = np.empty(layout.OBS_DIM, dtype=np.float64)
        F = layout.FIELDS
        a, b = p.idx.root_qpos, p.idx.root_qvel
        quat = d.qpos[a + 3 : a + 7]
        obs[F["joint_pos"]] = d.qpos[p.idx.qpos_joints]
        obs[F["gravity"]] = -quat_to_mat(quat)[2]  # R^T [0, 0, -1]
        obs[F["ang_vel"]] = d.qvel[b + 3 : b + 6]
        yaw = yaw_of(quat)
        c, s = math.cos(yaw), math.sin(yaw)
        cv, sv = c, s
        if self._command_frame:
            fy = self._velocity_frame_yaw(yaw)
            cv, sv = math.cos(fy), math.sin(fy)
        vx, vy, vz = d.qvel[b : b + 3].tolist()
        bx, by = d.qpos[a : a + 2].tolist()
        gx, gy = self.goal[0] - bx, self.goal[1] - by
        gx, gy = steering.cap_goal(gx, gy, self.goal_obs_max_m)
        ang = 2 * math.pi * self.phase
        lv, ph, gl = F["lin_vel"].start, F["phase"].start, F["goal"].start
        obs[lv], obs[lv + 1], obs[lv + 2] = cv * vx + sv * vy, -sv * vx + cv * vy, vz
        obs[ph], obs[ph + 1] = math.sin(ang), math.cos(ang)
        obs[gl], obs[gl + 1] = c * gx + s * gy, -s * gx + c * gy
        if self.randomizer is not None:
            obs += self.randomizer.noise()
        return (obs * self.mask).astype(np.float32)

    def desired_velocity(self) -> np.ndarray:
        """(3,) desired base velocity in the world (m/s) for the current task and state."""
        p = self.physics
        if self.spec_task.uses_goal:
            delta = self.goal - p.base_pos()[:2]
            dist = float(np.linalg.norm(delta))
            vel = np.array([*self.goal_vel, 0.0])
            if dist <= self.cfg.goal_reached:
                return vel
            return vel + np.array([*(self.cfg.goal_speed * delta / dist), 0.0])
        if self.spec_task.uses_gait:
            yaw = self.yaw0 if self._trot_initial_heading else p.yaw()
            v = self.cfg.gait.forward_speed
            return np.array([math.cos(yaw) * v, math.sin(yaw) * v, 0.0])
        return np.zeros(3)

    def _joint_pos_ref(self, phase: float) -> np.ndarray:
        """(12,) the reference joints (rad) at ``phase``, steered as :meth:`reference_steer`."""
        if self._spin_rate:
            stride, turn, spin = self.reference_steer()
            return self.gait.joint_reference(phase, turn, spin, stride)
        return self.gait.joint_reference(phase, self.reference_turn())

    def _reward_inputs(self, feet: np.ndarray, body: bool) -> R.RewardInputs:
        """The quantities the weighted reward terms read; those of terms with zero weight are
        not computed (left at zero) to keep the step cheap."""
        p = self.physics
        w = self.weights
        base = p.base_pos()
        goal_dir = None
        if "heading" in w:
            dx, dy = float(self.goal[0] - base[0]), float(self.goal[1] - base[1])
            n = math.hypot(dx, dy)
            world_dir = np.array([dx / n, dy / n, 0.0]) if n > 1e-9 else np.array([1.0, 0.0, 0.0])
            goal_dir = quat_to_mat(p.base_quat()).T @ world_dir
        clearance = "foot_clearance" in w
        placement = "foot_placement" in w
        phase = self.phase
        foot_height = p.foot_height() if clearance else _ZERO4
        base_height = float(base[2])
        if self._ground_heights:
            assert self.terrain is not None
            xy = np.vstack([base[None, :2], p.foot_pos()[:, :2]]) if clearance else base[None, :2]
            ground = self.terrain.ground(p.data, xy)
            base_height -= float(ground[0])
            if clearance:
                foot_height = foot_height - ground[1:]
        return R.RewardInputs(
            gravity_body=p.gravity_in_body(),
            base_height=base_height,
            base_vel=p.base_lin_vel_world(),
            base_vel_target=self.desired_velocity() if "base_velocity" in w else _ZERO3,
            joint_torque=p.joint_torque(),
            joint_vel=p.joint_vel(),
            joint_pos=p.joint_pos(),
            foot_contacts=feet,
            body_contact=body,
            yaw_rate=p.yaw_rate_world() if "yaw_velocity" in w else 0.0,
            foot_height=foot_height,
            foot_vel=p.foot_vel_world() if clearance or "foot_slip" in w else _ZERO42,
            base_xy=base[:2],
            foot_xy=p.foot_pos()[:, :2] if placement else _ZERO42,
            target_height=self.cfg.target_height,
            swing_height=self.cfg.gait.swing_height,
            joint_pos_ref=(self._joint_pos_ref(phase) if "joint_reference" in w else None),
            contact_ref=self.gait.contact_reference(phase) if "contact_reference" in w else None,
            goal_dir_body=goal_dir,
            goal_xy=self.goal if "goal_position" in w else None,
            yaw_rate_target=self.desired_yaw_rate() if "yaw_velocity" in w else 0.0,
            yaw_rate_alpha=self.cfg.yaw_rate_alpha,
            goal_position_radius=self.cfg.goal_position_radius,
            foot_stumbles=p.foot_stumbles(self._stumble_cos) if "foot_stumble" in w else None,
            goal_hold_error=(
                goals.hold_error(self.hold_offset, base[:2], self.goal) if self._holds else None
            ),
        )

    # --- exact save / restore (resumable training) -------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue this episode exactly (physics, filter, clock, RNG)."""
        m, d = self.model, self.physics.data
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        phys = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, phys, spec)
        fx, fy = self.filter.state()
        return {
            "physics": phys,
            "filter_x": fx,
            "filter_y": fy,
            "t": self.t,
            "steps": self.steps,
            "phase0": self.phase0,
            "yaw0": self.yaw0,
            "goal": self.goal.copy(),
            "goal_vel": self.goal_vel.copy(),
            "hold_offset": self.hold_offset.copy(),
            "goal_switch": self.goal_switch.copy(),
            "init_pose": self.init_pose,
            "rng": self.np_random.bit_generator.state,
            "randomize": None if self.randomizer is None else self.randomizer.get_state(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a :meth:`get_state` snapshot."""
        m, d = self.model, self.physics.data
        mujoco.mj_setState(m, d, np.asarray(state["physics"]), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(m, d)
        self.filter._x = np.array(state["filter_x"])
        self.filter._y = np.array(state["filter_y"])
        self.t = float(state["t"])
        self.steps = int(state["steps"])
        self.phase0 = float(state["phase0"])
        self.yaw0 = float(state.get("yaw0", 0.0))
        self.goal = np.array(state["goal"])
        self.goal_vel = np.array(state.get("goal_vel", (0.0, 0.0)))
        self.hold_offset = np.array(state.get("hold_offset", (np.nan, np.nan)), dtype=np.float64)
        self.goal_switch = np.array(state.get("goal_switch", (np.nan,) * 3), dtype=np.float64)
        self.init_pose = str(state["init_pose"])
        self.np_random.bit_generator.state = state["rng"]
        if self.randomizer is not None and state.get("randomize") is not None:
            self.randomizer.set_state(state["randomize"])
        self._bad_qacc = self.physics.instability_count()

    # --- rendering ----------------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """An RGB frame (H, W, 3) uint8 from a camera tracking the trunk."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self._height, self._width)
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = self.physics.idx.trunk
            cam.distance = 2.2
            cam.azimuth = 135.0
            cam.elevation = -20.0
            self._camera = cam
        self._renderer.update_scene(self.physics.data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
