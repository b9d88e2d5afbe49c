"""One policy step of many :class:`LocomotionEnv` at once: the batch path of :class:`VectorEnv`.

``LocomotionEnv.step`` is the reference: per robot it maps the action, filters it, sets the
PD reference rate, runs ``mj_step`` (40 substeps) and then computes the observation, the table
S3 terms and the terminations in Python, about 0.3 ms per robot. Here only the parts that must
touch one ``MjData`` run per robot (set ``ctrl``, ``mj_step``, copy a few fields into rows of
preallocated ``(n, ...)`` arrays); the action map, the filter, the observation, every reward
term and the terminations are computed once for the batch with numpy over those rows.

The envs stay the owners of their state: the batch writes the filter state, clock and step count
back into each env every step, and :meth:`BatchStepper.sync` reads an env's state in again after
it was reset or restored, so ``get_state``/``set_state``/``reset`` of the envs work as before.
Each env's goal is read every step (scenario hooks move it).

Results equal the reference up to the last bit of numpy's ``exp``, ``arccos`` and ``arctan2``
(and MuJoCo's own quaternion-to-matrix diagonal, which rounds differently from the same formula
in numpy): about 1e-16; ``tests/test_batch.py`` checks every term, observation and termination to
1e-9 on recorded episodes of every task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from time import thread_time

import mujoco
import numpy as np

from melacli.env import batch_rewards as BR
from melacli.env import goals, layout, steering
from melacli.env.gait import PAIR_OFFSET
from melacli.env.locomotion import LocomotionEnv
from melacli.env.physics import _BADQACC, _BADQPOS, _BADQVEL
from melacli.env.terrain import ground_heights
from melacli.errors import MelaError

_STATE = mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL | mujoco.mjtState.mjSTATE_ACT


@dataclass(frozen=True)
class _DataViews:
    """Numpy views of one MjData's fields that a batch step reads or writes."""

    ctrl: np.ndarray  # (nu,)
    actuator_force: np.ndarray  # (nu,) Nm
    warnings: np.ndarray  # (mjNWARNING,) counters
    geom_xpos: np.ndarray  # (ngeom, 3) m
    cvel: np.ndarray  # (nbody, 6) com-based spatial velocity (ang, lin)
    subtree_com: np.ndarray  # (nbody, 3) m


@dataclass
class BatchStep:
    """What one batch step gives, over ``n`` robots (see :meth:`BatchStepper.finish`)."""

    obs: np.ndarray  # (n, 25) float32; 0 where diverged
    reward: np.ndarray  # (n,) float64; 0 where diverged
    terminated: np.ndarray  # (n,) bool; True where diverged
    truncated: np.ndarray  # (n,) bool (time limit, not terminated)
    diverged: np.ndarray  # (n,) bool
    terms: dict[str, np.ndarray]  # term -> (n,) unweighted; 0 where diverged
    foot_contacts: np.ndarray  # (n, 4) bool; False where diverged
    body_contact: np.ndarray  # (n,) bool; False where diverged
    time: np.ndarray  # (n,) s, the envs' clocks after the step


def quat_rows(quat: np.ndarray) -> dict[str, np.ndarray]:
    """The rotation matrix entries (body to world) of unit quaternions ``quat`` (n, 4) wxyz,
    as ``mju_quat2Mat`` forms them: keys ``r00`` .. ``r22``, each (n,)."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    q00, q01, q02, q03 = w * w, w * x, w * y, w * z
    q11, q12, q13 = x * x, x * y, x * z
    q22, q23, q33 = y * y, y * z, z * z
    return {
        "r00": q00 + q11 - q22 - q33,
        "r01": 2 * (q12 - q03),
        "r02": 2 * (q13 + q02),
        "r10": 2 * (q12 + q03),
        "r11": q00 - q11 + q22 - q33,
        "r12": 2 * (q23 - q01),
        "r20": 2 * (q13 - q02),
        "r21": 2 * (q23 + q01),
        "r22": q00 - q11 - q22 + q33,
    }


def yaw_of_quats(quat: np.ndarray) -> np.ndarray:
    """(n,) heading (rad) of unit quaternions (n, 4) wxyz (:func:`physics.yaw_of` per row)."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def tilt_of_quats(quat: np.ndarray) -> np.ndarray:
    """(n,) angle (rad) between body z and world z of quaternions (n, 4) (``Physics.tilt``)."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    r22 = w * w - x * x - y * y + z * z
    return np.arccos(np.minimum(1.0, np.maximum(-1.0, r22)))


class BatchStepper:
    """Steps the envs ``envs`` (one task, one config, models of one size) as a batch.

    Use per policy step: ``ctrl = controls(actions)``, then ``physics(idx, ctrl)`` for every
    chunk of env indices (threads may run the chunks: MuJoCo releases the GIL), then
    :meth:`finish`. After resetting or restoring envs, call :meth:`sync` with their indices.
    """

    def __init__(self, envs: list[LocomotionEnv]) -> None:
        if not envs:
            raise MelaError("batch: no envs")
        e0 = envs[0]
        for e in envs[1:]:
            if e.cfg != e0.cfg:
                raise MelaError("batch: every env of a batch must have the same config")
            if (e.model.nq, e.model.nv, e.model.na, e.model.nu) != (
                e0.model.nq,
                e0.model.nv,
                e0.model.na,
                e0.model.nu,
            ):
                raise MelaError("batch: every env's model must have the same state size")
        self.envs = envs
        self.n = n = len(envs)
        self.datas = [e.physics.data for e in envs]
        self.models = [e.model for e in envs]
        # numpy views of the MjData fields read every step, made once (they stay valid for the
        # MjData's life): one attribute lookup through the bindings costs more than the copy
        self._views = [
            _DataViews(
                d.ctrl, d.actuator_force, d.warning.number, d.geom_xpos, d.cvel, d.subtree_com
            )
            for d in self.datas
        ]
        idx = e0.physics.idx
        self.idx = idx
        m = e0.model
        self.nq, self.nv = m.nq, m.nv
        self._state = np.zeros((n, mujoco.mj_stateSize(m, _STATE)))
        self._qpos = self._state[:, : m.nq]
        self._qvel = self._state[:, m.nq : m.nq + m.nv]
        self._act_all = self._state[:, m.nq + m.nv :]
        self._force = np.zeros((n, m.nu))
        self._warn = np.zeros((n, len(self._views[0].warnings)), dtype=np.int64)
        self._foot_body = m.geom_bodyid[idx.foot_geoms].copy()
        self._foot_radius = m.geom_size[idx.foot_geoms, 0].copy()
        n_feet = len(idx.foot_geoms)
        self._foot_xpos = np.zeros((n, n_feet, 3))
        self._foot_cvel = np.zeros((n, n_feet, 6))
        self._com = np.zeros((n, 3))
        # geom codes as Physics.contacts_with_trunk: -1 world, 0..3 foot, 4 robot, 5 trunk
        self._codes = [np.asarray(e.physics._geom_code, dtype=np.int64) for e in envs]
        self._contacts: list[np.ndarray] = [np.zeros((0, 2), dtype=np.int64)] * n
        self._normal_z: list[np.ndarray] = [np.zeros(0)] * n  # contact normals' z (foot_stumble)
        # per-env constants of one config
        self.weights = dict(e0.weights)
        w = self.weights
        self._feet_needed = any(k in w for k in ("foot_clearance", "foot_placement", "foot_slip"))
        self._stumble = "foot_stumble" in w
        self._stumble_cos = e0._stumble_cos
        self._ground_heights = e0._ground_heights  # env.terrain.heights == "ground"
        self.period = e0.period
        self.nstep = e0.n_substeps
        self.max_steps = e0.max_steps
        self.gait = e0.gait
        self.cfg = e0.cfg
        self.task = e0.spec_task
        self._act_index = e0._act_index
        self._b0, self._b1, self._a1 = e0.filter._b0, e0.filter._b1, e0.filter._a1
        # per-row state, read from the envs by sync()
        self._mask = np.zeros((n, layout.OBS_DIM))
        self._mid = np.zeros((n, layout.ACT_DIM))
        self._half = np.zeros((n, layout.ACT_DIM))
        self._fx = np.zeros((n, layout.ACT_DIM))
        self._fy = np.zeros((n, layout.ACT_DIM))
        self._act = np.zeros((n, layout.ACT_DIM))
        self._t = np.zeros(n)
        self._steps = np.zeros(n, dtype=np.int64)
        self._phase0 = np.zeros(n)
        self._yaw0 = np.zeros(n)
        self._bad0 = np.zeros(n, dtype=np.int64)
        self._goal = np.zeros((n, 2))
        self._goal_vel = np.zeros((n, 2))
        self._randomized = all(e.randomizer is not None for e in envs)
        self._motors = [e.motor for e in envs]
        self._plain_motor = all(mm.kind == "peak" for mm in self._motors)
        self.mj_step_s = np.zeros(n)
        """(n,) CPU seconds (of the stepping thread) spent inside ``mj_step`` per env so far:
        the raw physics cost of exactly the states this batch visited (``mela bench env``)."""
        self.sync(range(n))

    # --- state exchange with the envs ----------------------------------------------------------
    def sync(self, rows: range | list[int] | np.ndarray) -> None:
        """Read the state of the envs at ``rows`` (after a reset, set_state, a new action map
        or observation mask): filter, PD references, clock, step count, gait phase, heading,
        warning counts."""
        ia = self._act_index
        for i in rows:
            e = self.envs[i]
            self._mask[i] = e.mask
            self._mid[i] = e._ref_mid
            self._half[i] = e._ref_half
            fx, fy = e.filter.state()
            self._fx[i] = fx
            self._fy[i] = fy
            self._act[i] = e.physics.data.act[ia]
            self._t[i] = e.t
            self._steps[i] = e.steps
            self._phase0[i] = e.phase0
            self._yaw0[i] = e.yaw0
            self._bad0[i] = e._bad_qacc

    def goals(self) -> np.ndarray:
        """(n, 2) each env's goal (world, m) as read at the last :meth:`physics` call."""
        return self._goal.copy()

    def controls(self, actions: np.ndarray) -> np.ndarray:
        """(n, nu) PD reference rates (rad/s) for ``actions`` (n, 12): the action map, the
        Butterworth filter (its state advanced and written back into each env's filter) and
        :func:`melacli.env.control.reference_rate`, as ``LocomotionEnv.step`` computes them."""
        a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        if self._randomized:
            a = np.stack([e.randomizer.delay(ai) for e, ai in zip(self.envs, a)])
        ref = self._mid + a * self._half
        if self.envs[0]._filter_on:
            y = self._b0 * ref + self._b1 * self._fx - self._a1 * self._fy
            self._fx, self._fy = ref, y
            for e, xi, yi in zip(self.envs, ref, y):
                e.filter._x = xi
                e.filter._y = yi
            target = y
        else:
            target = ref
        limit = self.envs[0]._rate_limit
        return np.clip((target - self._act) / self.period, -limit, limit)

    def physics(self, rows: np.ndarray | range, ctrl: np.ndarray) -> None:
        """Set ``ctrl`` (n, nu), step the physics and copy the fields of the envs at ``rows``
        into the batch arrays (one thread per chunk of rows may call this at once)."""
        ia = self._act_index
        feet, fb, trunk = self.idx.foot_geoms, self._foot_body, self.idx.trunk
        need_feet = self._feet_needed
        for i in rows:
            m, d, v = self.models[i], self.datas[i], self._views[i]
            v.ctrl[ia] = ctrl[i]
            if self._randomized:
                self.envs[i].randomizer.push(d, float(self._t[i]))
            t0 = thread_time()
            if self._plain_motor:
                mujoco.mj_step(m, d, nstep=self.nstep)
            else:
                self._motors[i].advance(d, self.nstep)
            self.mj_step_s[i] += thread_time() - t0
            mujoco.mj_getState(m, d, self._state[i], _STATE)
            self._force[i] = v.actuator_force
            self._warn[i] = v.warnings
            self._contacts[i] = d.contact.geom
            if self._stumble:
                self._normal_z[i] = d.contact.frame[:, 2]
            if need_feet:
                self._foot_xpos[i] = v.geom_xpos[feet]
                self._foot_cvel[i] = v.cvel[fb]
                self._com[i] = v.subtree_com[trunk]
            env = self.envs[i]
            env.advance_goal()
            self._goal[i] = env.goal
            self._goal_vel[i] = env.goal_vel

    # --- the batch computation -----------------------------------------------------------------
    def _contact_flags(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Foot contacts (n, 4), non-foot robot contact (n,) and trunk contact (n,), bool, as
        ``Physics.contacts_with_trunk`` per env, and the feet stumbling (n, 4) bool as
        ``Physics.foot_stumbles`` when the foot_stumble term is weighted (else None)."""
        n = self.n
        feet = np.zeros((n, len(self.idx.foot_geoms)), dtype=bool)
        body = np.zeros(n, dtype=bool)
        trunk = np.zeros(n, dtype=bool)
        stumbles = np.zeros_like(feet) if self._stumble else None
        counts = [c.shape[0] for c in self._contacts]
        if not any(counts):
            return feet, body, trunk, stumbles
        codes = np.concatenate(
            [code[c] for code, c in zip(self._codes, self._contacts) if c.shape[0]]
        )
        rows = np.repeat(np.arange(n), counts)
        c1, c2 = codes[:, 0], codes[:, 1]
        cross = (c1 < 0) != (c2 < 0)  # robot-world contacts only
        c = np.where(c1 >= 0, c1, c2)[cross]
        r = rows[cross]
        foot = c < 4
        feet[r[foot], c[foot]] = True
        body[r[~foot]] = True
        trunk[r[c == 5]] = True
        if stumbles is not None:
            nz = np.abs(np.concatenate([z for z in self._normal_z if z.shape[0]]))[cross]
            hit = foot & (nz < self._stumble_cos)
            stumbles[r[hit], c[hit]] = True
        return feet, body, trunk, stumbles

    def _desired_velocity(self, base_xy: np.ndarray, yaw: np.ndarray) -> np.ndarray:
        """(n, 3) desired base velocity in the world (m/s), ``desired_velocity`` per env."""
        out = np.zeros((self.n, 3))
        cfg = self.cfg
        if self.task.uses_goal:
            delta = self._goal - base_xy
            dist = np.sqrt(delta[:, 0] * delta[:, 0] + delta[:, 1] * delta[:, 1])
            far = dist > cfg.goal_reached
            safe = np.where(far, dist, 1.0)[:, None]
            out[:, :2] = self._goal_vel + np.where(far[:, None], cfg.goal_speed * delta / safe, 0.0)
        elif self.task.uses_gait:
            h = self._yaw0 if self.envs[0]._trot_initial_heading else yaw
            v = cfg.gait.forward_speed
            out[:, 0] = np.cos(h) * v
            out[:, 1] = np.sin(h) * v
        return out

    def _reference_turns(self, yaw: np.ndarray, base_xy: np.ndarray) -> np.ndarray | None:
        """(n,) the heading-holding reference's turns (``LocomotionEnv.reference_turn`` per
        env, from the trunk yaws ``yaw`` (n,) and positions ``base_xy`` (n, 2)); None when the
        reference is straight."""
        e0 = self.envs[0]
        if not e0._heading_gain:
            return None
        if self.task.uses_goal:
            err, d2 = steering.bearing_error(yaw, base_xy, self._goal)
            err = np.where(d2 <= self.cfg.goal_reached**2, 0.0, err)
        else:
            err = steering.wrap(yaw - self._yaw0)
        return steering.heading_turn(err, e0._heading_gain, e0._heading_turn_max)

    def _joint_pos_refs(
        self, phase: np.ndarray, yaw: np.ndarray, base_xy: np.ndarray
    ) -> np.ndarray:
        """(n, 12) reference joints (rad), steered as ``LocomotionEnv.reference_steer`` per env."""
        turns = self._reference_turns(yaw, base_xy)
        if not self.envs[0]._spin_rate:
            return self.gait.joint_references(phase, turns)
        err, d2 = steering.bearing_error(yaw, base_xy, self._goal)
        stride, turn, spin = steering.spin_steer(
            err,
            d2,
            self.cfg.goal_reached,
            self.cfg.gait,
            np.zeros(self.n) if turns is None else turns,
        )
        return self.gait.joint_references(phase, turn, spin, stride)

    def _goal_dir_body(self, rot: dict[str, np.ndarray], base_xy: np.ndarray) -> np.ndarray:
        """(n, 3) unit vector from the base to the goal in the body frame (heading term)."""
        d = self._goal - base_xy
        dist = np.hypot(d[:, 0], d[:, 1])
        ok = dist > 1e-9
        safe = np.where(ok, dist, 1.0)
        wx = np.where(ok, d[:, 0] / safe, 1.0)
        wy = np.where(ok, d[:, 1] / safe, 0.0)
        wz = np.zeros(self.n)
        out = np.empty((self.n, 3))
        for j in range(3):
            out[:, j] = rot[f"r0{j}"] * wx + rot[f"r1{j}"] * wy + rot[f"r2{j}"] * wz
        return out

    def _foot_vel(self) -> np.ndarray:
        """(n, 4, 2) horizontal foot velocities in the world (m/s): ``mj_objectVelocity`` of
        each foot geom (the body's spatial velocity moved from the subtree COM to the geom)."""
        cv = self._foot_cvel
        ang, lin = cv[..., :3], cv[..., 3:]
        dif = self._foot_xpos - self._com[:, None, :]
        # the x and y rows of lin - dif x ang (mju_cross's formula)
        out = np.empty(dif.shape[:2] + (2,))
        out[..., 0] = lin[..., 0] - (dif[..., 1] * ang[..., 2] - dif[..., 2] * ang[..., 1])
        out[..., 1] = lin[..., 1] - (dif[..., 2] * ang[..., 0] - dif[..., 0] * ang[..., 2])
        return out

    def finish(self) -> BatchStep:
        """Observation, reward terms and terminations of the step just simulated; advances
        the envs' clocks and step counts."""
        self._t += self.period
        self._steps += 1
        for e, t, k in zip(self.envs, self._t.tolist(), self._steps.tolist()):
            e.t = t
            e.steps = k
        qpos, qvel = self._qpos, self._qvel
        self._act[:] = self._act_all[:, self._act_index]
        with np.errstate(all="ignore"):  # a diverged row may hold inf or NaN
            finite = np.isfinite(np.add.reduce(qpos, axis=1)) & (
                np.max(np.abs(qvel), axis=1, initial=0.0) < 1e3
            )
        unstable = self._warn[:, _BADQPOS] + self._warn[:, _BADQVEL] + self._warn[:, _BADQACC]
        diverged = ~finite | (unstable > self._bad0)
        if diverged.any():
            with np.errstate(all="ignore"):
                return self._finish(diverged)
        return self._finish(diverged)

    def _finish(self, diverged: np.ndarray) -> BatchStep:
        """:meth:`finish` after the clocks and the divergence check."""
        idx = self.idx
        qpos, qvel = self._qpos, self._qvel
        a, b = idx.root_qpos, idx.root_qvel
        quat = qpos[:, a + 3 : a + 7]
        rot = quat_rows(quat)
        gravity = -np.stack([rot["r20"], rot["r21"], rot["r22"]], axis=1)
        ang_vel = qvel[:, b + 3 : b + 6]
        lin_world = qvel[:, b : b + 3]
        base = qpos[:, a : a + 3]
        base_xy = base[:, :2]
        joint_pos = qpos[:, idx.qpos_joints]
        yaw = yaw_of_quats(quat)
        phase = (self._phase0 + self._t / self.gait.period) % 1.0
        command_frame = self.envs[0]._command_frame
        # one desired velocity for the command frame and the base-velocity term
        want = (
            self._desired_velocity(base_xy, yaw)
            if command_frame or "base_velocity" in self.weights
            else None
        )
        vel_yaw = yaw
        if command_frame:
            assert want is not None
            moving = want[:, 0] * want[:, 0] + want[:, 1] * want[:, 1] > 1e-12
            vel_yaw = np.where(moving, np.arctan2(want[:, 1], want[:, 0]), yaw)
        obs = self._observation(
            joint_pos, gravity, ang_vel, lin_world, base_xy, yaw, phase, vel_yaw
        )
        feet, body, trunk, stumbles = self._contact_flags()
        inputs = self._reward_inputs(
            rot, gravity, base, lin_world, ang_vel, joint_pos, feet, body, yaw, phase, want
        )
        inputs.foot_stumbles = stumbles
        reward, terms = BR.compute(inputs, self.weights)
        terminated = self._terminations(body, trunk, quat)
        truncated = (self._steps >= self.max_steps) & ~terminated
        if diverged.any():
            keep = ~diverged
            obs[diverged] = 0.0
            reward = np.where(keep, reward, 0.0)
            terms = {k: np.where(keep, v, 0.0) for k, v in terms.items()}
            feet[diverged] = False
            body = body & keep
            terminated = terminated | diverged
            truncated = truncated & keep
        return BatchStep(
            obs=obs,
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            diverged=diverged,
            terms=terms,
            foot_contacts=feet,
            body_contact=body,
            time=self._t.copy(),
        )

    def _observation(
        self,
        joint_pos: np.ndarray,
        gravity: np.ndarray,
        ang_vel: np.ndarray,
        lin_world: np.ndarray,
        base_xy: np.ndarray,
        yaw: np.ndarray,
        phase: np.ndarray,
        vel_yaw: np.ndarray,
    ) -> np.ndarray:
        """(n, 25) float32 observations in the layout of :mod:`melacli.env.layout`, masked;
        the base velocity in the frame of yaw ``vel_yaw`` (n,) (``env.lin_vel_frame``)."""
        obs = np.empty((self.n, layout.OBS_DIM))
        F = layout.FIELDS
        c, s = np.cos(yaw), np.sin(yaw)
        cv, sv = (c, s) if vel_yaw is yaw else (np.cos(vel_yaw), np.sin(vel_yaw))
        vx, vy, vz = lin_world[:, 0], lin_world[:, 1], lin_world[:, 2]
        gx, gy = self._goal[:, 0] - base_xy[:, 0], self._goal[:, 1] - base_xy[:, 1]
        gx, gy = steering.cap_goal(gx, gy, self.envs[0].goal_obs_max_m)
        ang = (2 * math.pi) * phase
        lv, ph, gl = F["lin_vel"].start, F["phase"].start, F["goal"].start
        obs[:, F["joint_pos"]] = joint_pos
        obs[:, F["gravity"]] = gravity
        obs[:, F["ang_vel"]] = ang_vel
        obs[:, lv] = cv * vx + sv * vy
        obs[:, lv + 1] = -sv * vx + cv * vy
        obs[:, lv + 2] = vz
        obs[:, ph] = np.sin(ang)
        obs[:, ph + 1] = np.cos(ang)
        obs[:, gl] = c * gx + s * gy
        obs[:, gl + 1] = -s * gx + c * gy
        if self._randomized:
            obs += np.stack([e.randomizer.noise() for e in self.envs])
        return (obs * self._mask).astype(np.float32)

    def _reward_inputs(
        self,
        rot: dict[str, np.ndarray],
        gravity: np.ndarray,
        base: np.ndarray,
        lin_world: np.ndarray,
        ang_vel: np.ndarray,
        joint_pos: np.ndarray,
        feet: np.ndarray,
        body: np.ndarray,
        yaw: np.ndarray,
        phase: np.ndarray,
        desired_vel: np.ndarray | None,
    ) -> BR.BatchRewardInputs:
        """The inputs of the weighted terms (``LocomotionEnv._reward_inputs`` per env);
        ``desired_vel`` (n, 3): :meth:`_desired_velocity`, given when the base-velocity term is
        weighted."""
        w = self.weights
        idx = self.idx
        base_xy = base[:, :2]
        clearance = "foot_clearance" in w
        ground = self._ground_under(base_xy, clearance) if self._ground_heights else None
        s = BR.BatchRewardInputs(
            gravity_body=gravity,
            base_height=base[:, 2] if ground is None else base[:, 2] - ground[:, 0],
            base_vel=lin_world,
            base_vel_target=desired_vel if "base_velocity" in w else None,
            joint_torque=self._force[:, idx.actuators],
            joint_vel=self._qvel[:, idx.qvel_joints],
            joint_pos=joint_pos,
            foot_contacts=feet,
            body_contact=body,
            target_height=self.cfg.target_height,
            swing_height=self.cfg.gait.swing_height,
            base_xy=base_xy,
        )
        if "yaw_velocity" in w:
            s.yaw_rate = rot["r20"] * ang_vel[:, 0] + rot["r21"] * ang_vel[:, 1]
            s.yaw_rate = s.yaw_rate + rot["r22"] * ang_vel[:, 2]
            s.yaw_rate_alpha = self.cfg.yaw_rate_alpha
            gain = self.envs[0]._yaw_rate_gain
            if gain:
                err, d2 = steering.bearing_error(yaw, base_xy, self._goal)
                s.yaw_rate_target = steering.yaw_rate_target(err, d2, gain, self.cfg.yaw_rate_max)
        if clearance:
            s.foot_height = self._foot_xpos[:, :, 2] - self._foot_radius
            if ground is not None:
                s.foot_height = s.foot_height - ground[:, 1:]
        if clearance or "foot_slip" in w:
            s.foot_vel = self._foot_vel()
        if "foot_placement" in w:
            s.foot_xy = self._foot_xpos[:, :, :2]
        if "joint_reference" in w:
            s.joint_pos_ref = self._joint_pos_refs(phase, yaw, base_xy)
        if "contact_reference" in w:
            s.contact_ref = np.mod(phase[:, None] + PAIR_OFFSET, 1.0) < 0.5
        if "heading" in w:
            s.goal_dir_body = self._goal_dir_body(rot, base_xy)
        if "goal_position" in w:
            s.goal_xy = self._goal
            s.goal_position_radius = self.cfg.goal_position_radius
        if self.envs[0]._holds:  # each env's anchor, advanced by its advance_goal in physics()
            hold = np.stack([e.hold_offset for e in self.envs])
            s.goal_hold_error = goals.hold_error(hold, base_xy, self._goal)
        return s

    def _ground_under(self, base_xy: np.ndarray, feet: bool) -> np.ndarray:
        """(n, 1) or, with ``feet``, (n, 5) ground heights (m) under the trunk (and the four
        feet) of every env: ``Terrain.ground`` per env, in one batch call."""
        t = self.envs[0].terrain
        assert t is not None
        xy = base_xy[:, None, :]
        if feet:
            xy = np.concatenate([xy, self._foot_xpos[:, :, :2]], axis=1)
        centre = np.stack([v.geom_xpos[t.ids] for v in self._views])
        rot = np.stack([d.geom_xmat[t.ids] for d in self.datas]).reshape(self.n, -1, 3, 3)
        return ground_heights(centre, rot, t.half, xy)

    def _terminations(self, body: np.ndarray, trunk: np.ndarray, quat: np.ndarray) -> np.ndarray:
        """(n,) bool: ground contact (of the trunk or any non-foot geom) and tilt past the
        limit, as configured (``LocomotionEnv.step``)."""
        e0 = self.envs[0]
        term = np.zeros(self.n, dtype=bool)
        if e0._end_on_contact:
            term = (trunk if e0._end_on_trunk_only else body).copy()
        if e0._end_on_tilt:
            term = term | (tilt_of_quats(quat) > e0._tilt_limit)
        return term
