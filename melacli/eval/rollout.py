"""One seeded episode of a scenario with a policy, recorded as a trace (optionally rendered)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from melacli.eval import metrics as em
from melacli.eval.policies import PolicyFn
from melacli.eval.scenarios import TRUNK_GEOM, Scenario, ScenarioParams


@dataclass
class EpisodeResult:
    """One episode: its trace, metrics and verdict."""

    scenario: str
    episode: int
    seed: int
    success: bool
    diverged: bool
    metrics: dict[str, Any]
    trace: em.Trace
    frames: list[np.ndarray] = field(default_factory=list)


def episode_seeds(seed: int, episode: int) -> tuple[int, int]:
    """(terrain seed, env reset seed) of an episode."""
    a, b = np.random.SeedSequence([int(seed), int(episode)]).generate_state(2)
    return int(a), int(b)


class _Recorder:
    """Collects the per-step rows of a trace."""

    def __init__(self, env: Any) -> None:
        m = env.model
        self.rows: dict[str, list[Any]] = {k: [] for k in em.TRACE_FIELDS}
        self.terms: dict[str, list[float]] = {}
        self.trunk = env.physics.idx.trunk
        self.trunk_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TRUNK_GEOM)
        self.robot_geoms = env.physics.idx.robot_geom_mask
        self.foot_bodies = m.geom_bodyid[env.physics.idx.foot_geoms].tolist()
        self._down = np.array([0.0, 0.0, -1.0])
        self._gid = np.zeros(1, dtype=np.int32)

    def surface_below(self, env: Any, pos: np.ndarray, body: int) -> float:
        """Height (m) of the first surface below ``pos`` that is not part of ``body`` (0 if
        none), by a MuJoCo ray straight down."""
        dist = mujoco.mj_ray(env.model, env.physics.data, pos, self._down, None, 1, body, self._gid)
        return float(pos[2] - dist) if dist >= 0 else 0.0

    def ground_under(self, env: Any, pos: np.ndarray) -> float:
        """Height (m) of the ground the robot stands on: the surface below the trunk centre or,
        where lower, the mean of the surfaces below the four feet. On a floor or a plane the
        two agree; where the trunk passes over a slab with the feet beside it, it is the floor
        the feet are on, not the slab's top (which made a robot trotting upright over a slab
        count as not upright)."""
        feet = env.physics.foot_pos()
        under = [self.surface_below(env, f, b) for f, b in zip(feet, self.foot_bodies)]
        return min(self.surface_below(env, pos, self.trunk), sum(under) / len(under))

    def trunk_touches_world(self, env: Any) -> bool:
        d = env.physics.data
        for g1, g2 in d.contact.geom[: d.ncon].tolist():
            if g1 == self.trunk_geom and not self.robot_geoms[g2]:
                return True
            if g2 == self.trunk_geom and not self.robot_geoms[g1]:
                return True
        return False

    def add(self, env: Any, action: np.ndarray, info: dict, reward: float, gate: Any) -> None:
        p = env.physics
        pos = p.base_pos()
        ground = self.ground_under(env, pos)
        roll, pitch = p.roll_pitch()
        r = self.rows
        r["time"].append(env.t)
        r["base_pos"].append(pos)
        r["base_quat"].append(p.base_quat())
        r["base_lin_vel"].append(p.base_lin_vel_world())
        r["base_ang_vel"].append(p.base_ang_vel_body())
        r["rpy"].append((roll, pitch, p.yaw()))
        r["tilt"].append(p.tilt())
        r["ground"].append(ground)
        r["height"].append(pos[2] - ground)
        r["forward_speed"].append(p.lin_vel_heading()[0])
        r["yaw_rate"].append(p.yaw_rate_world())
        r["joint_pos"].append(p.joint_pos())
        r["joint_vel"].append(p.joint_vel())
        r["action"].append(np.asarray(action, np.float64))
        r["reference"].append(np.asarray(info.get("reference", np.full(12, np.nan))))
        r["torque"].append(p.joint_torque())
        r["foot_contact"].append(np.asarray(info.get("foot_contacts", np.zeros(4, bool))))
        r["foot_height"].append(p.foot_height())
        r["foot_pos"].append(p.foot_pos())
        r["body_contact"].append(bool(info.get("body_contact", False)))
        r["trunk_contact"].append(self.trunk_touches_world(env))
        r["reward"].append(float(reward))
        r["goal"].append(np.asarray(env.goal, np.float64).copy())
        if gate is not None:
            r["gate"].append(np.asarray(gate, np.float64))
        for k, v in info.get("reward_terms", {}).items():
            self.terms.setdefault(k, []).append(float(v))

    def arrays(self) -> dict[str, np.ndarray]:
        shapes = {"base_pos": 3, "base_quat": 4, "base_lin_vel": 3, "base_ang_vel": 3, "rpy": 3}
        shapes |= {"joint_pos": 12, "joint_vel": 12, "action": 12, "reference": 12}
        shapes |= {"torque": 12, "foot_contact": 4, "foot_height": 4, "goal": 2}
        shapes |= {"foot_pos": (4, 3)}
        out: dict[str, np.ndarray] = {}
        for k, v in self.rows.items():
            if k == "gate" and not v:
                continue
            dtype = bool if k in ("foot_contact", "body_contact", "trunk_contact") else np.float64
            a = np.asarray(v, dtype=dtype)
            if not v and k in shapes:
                a = a.reshape(0, *np.atleast_1d(shapes[k]))
            out[k] = a
        return out


def run_episode(
    scenario: Scenario,
    params: ScenarioParams,
    policy: PolicyFn,
    seed: int,
    episode: int,
    render: bool = False,
    width: int = 320,
    height: int = 240,
) -> EpisodeResult:
    """Play episode ``episode`` of ``scenario`` with ``policy``; deterministic in ``seed``."""
    from melacli.env.locomotion import LocomotionEnv

    model_seed, env_seed = episode_seeds(seed, episode)
    model = scenario.build_model(params, np.random.default_rng(model_seed))
    env = LocomotionEnv(
        scenario.task,
        scenario.env_config(params),
        render_mode="rgb_array" if render else None,
        model=model,
        width=width,
        height=height,
    )
    try:
        env.mask = np.ones_like(env.mask)  # full observation; each policy masks its own
        if getattr(policy, "action_map", None) is not None:
            env.set_action_map(policy.action_map)  # the policy's actions mean what they did
        if getattr(policy, "lin_vel_frame", None) is not None:
            env.set_lin_vel_frame(policy.lin_vel_frame)  # ... and it sees what it saw
        if getattr(policy, "goal_obs_max_m", None) is not None:
            env.set_goal_obs_max(policy.goal_obs_max_m)  # ... as near as it sees its goal
        if getattr(policy, "trot_goal_m", 0.0):
            env.set_trot_goal(policy.trot_goal_m)  # ... its goal ahead too (trotting)
        obs, _ = env.reset(seed=env_seed, options=scenario.reset_options(params, episode))
        state: dict[str, Any] = {}
        scenario.begin(env, params, state)
        start_upright = bool(
            em.is_upright(env.physics.tilt(), _height_above_ground(env), env.cfg.target_height)
        )
        policy.reset(env)
        rec = _Recorder(env)
        frames = [env.render()] if render else []
        diverged = nonfinite = False
        while True:
            scenario.hook(env, env.t, params, state)
            action, gate = policy.act(obs, env)
            if not np.isfinite(action).all():  # MuJoCo would zero it and the pose might count
                nonfinite = True
                break
            obs, reward, term, trunc, info = env.step(action)
            if info.get("diverged"):
                diverged = True
                break
            rec.add(env, action, info, reward, gate)
            if render:
                frames.append(env.render())
            if term or trunc:
                break
        tr = em.Trace(
            data=rec.arrays(),
            dt=env.period,
            target_height=env.cfg.target_height,
            reference_speed=env.cfg.gait.forward_speed,
            gait_period=env.cfg.gait.period_s,
            torque_limit=env.model.actuator_forcerange[env.physics.idx.actuators, 1].copy(),
            reward_terms={k: np.asarray(v) for k, v in rec.terms.items()},
            info={
                "init_pose": env.init_pose,
                "start_upright": start_upright,
                "seed": env_seed,
                "diverged": diverged,
            },
        )
    finally:
        env.close()
    t_d = scenario.disturbance_time(tr, params)
    metrics = em.episode_metrics(tr, t_d, scenario.tracks_target, scenario.task != "fall-recovery")
    metrics |= scenario.extra_metrics(tr, params)
    ok = (not diverged) and (not nonfinite) and len(tr) > 0 and scenario.success(tr, params)
    metrics["diverged"] = diverged
    metrics["nonfinite_action"] = nonfinite
    return EpisodeResult(scenario.name, episode, env_seed, bool(ok), diverged, metrics, tr, frames)


def _height_above_ground(env: Any) -> float:
    pos = env.physics.base_pos()
    return pos[2] - _Recorder(env).ground_under(env, pos)
