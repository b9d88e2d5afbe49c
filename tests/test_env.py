"""The three locomotion environments: API, determinism, observations, rewards, poses,
termination, divergence, reset options."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import melacli.env  # noqa: F401  (registers the env ids)
from melacli.env import layout, poses, robot
from melacli.env.control import ActionMap
from melacli.env.gait import phase_vector
from melacli.env.physics import rot_z
from melacli.env.tasks import TABLE_S4, TASKS
from melacli.errors import MelaError

TASK_NAMES = list(TASKS)
POSE_NAMES = [p.name for p in poses.FALL_POSES]


def random_actions(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 12)).astype(np.float32)


def hold_action(joints: np.ndarray) -> np.ndarray:
    """The action whose reference is ``joints`` clipped to the default action bounds."""
    amap = ActionMap.from_config(None)
    q = np.clip(joints, amap.low, amap.high)
    return amap.to_action(q).astype(np.float32)


def rollout(env, seed: int, n: int, options: dict | None = None):
    obs, _ = env.reset(seed=seed, options=options)
    observations, rewards, infos = [obs], [], []
    for a in random_actions(seed, n):
        obs, r, terminated, truncated, info = env.step(a)
        observations.append(obs)
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), infos


# --- API --------------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
def test_check_env(make_env, task: str) -> None:
    # rendering needs an OpenGL context; it is not part of the headless test set
    env = make_env(task)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if "infinity" not in str(w.message)]
    assert not unexpected


@pytest.mark.parametrize("task", TASK_NAMES)
def test_registered_ids(task: str) -> None:
    env = gym.make(TASKS[task].env_id, config={"episode_s": 0.2})
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (layout.OBS_DIM,)
        assert env.unwrapped.spec_task.name == task
    finally:
        env.close()


def test_spaces(make_env) -> None:
    env = make_env("trotting")
    assert env.observation_space.shape == (25,) and env.observation_space.dtype == np.float32
    assert env.action_space.shape == (12,) and env.action_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, -1.0)
    np.testing.assert_array_equal(env.action_space.high, 1.0)
    assert env.n_substeps == 40 and env.period == pytest.approx(0.04)


# --- determinism -----------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
def test_same_seed_same_trajectory(make_env, task: str) -> None:
    free = {"episode_s": 2.0, "terminate_on_body_contact": False, "terminate_on_tilt": False}
    env_a, env_b = make_env(task, **free), make_env(task, **free)
    obs_a, rew_a, _ = rollout(env_a, 7, 50)
    obs_b, rew_b, _ = rollout(env_b, 7, 50)
    assert len(rew_a) == len(rew_b) == 50
    assert np.array_equal(obs_a, obs_b) and np.array_equal(rew_a, rew_b)
    # the same env re-seeded repeats itself too
    obs_c, rew_c, _ = rollout(env_a, 7, 50)
    assert np.array_equal(obs_a, obs_c) and np.array_equal(rew_a, rew_c)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_different_seeds_differ(make_env, task: str) -> None:
    env = make_env(task, episode_s=2.0)
    obs_a, _, _ = rollout(env, 1, 20)
    obs_b, _, _ = rollout(env, 2, 20)
    assert not np.array_equal(obs_a[0], obs_b[0])
    n = min(len(obs_a), len(obs_b))
    assert not np.array_equal(obs_a[:n], obs_b[:n])


# --- observations ----------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
def test_observation_layout_and_mask(make_env, task: str) -> None:
    env = make_env(task, episode_s=2.0)
    observations, _, _ = rollout(env, 3, 50)
    assert observations.dtype == np.float32 and observations.shape[1:] == (25,)
    assert np.isfinite(observations).all()
    used = TASKS[task].obs_fields
    for name, sl in layout.FIELDS.items():
        block = observations[:, sl]
        if name in used:
            assert np.any(block != 0.0), f"{task}: {name} is used but always 0"
        else:
            assert np.all(block == 0.0), f"{task}: {name} is not used but not 0"
    g = observations[:, layout.FIELDS["gravity"]]
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_gravity_upright(make_env, task: str) -> None:
    env = make_env(task, init_joint_noise=0.0)
    obs, _ = env.reset(seed=0, options={"pose": "stand", "yaw": 0.7})
    np.testing.assert_allclose(obs[layout.FIELDS["gravity"]], [0.0, 0.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(obs[layout.FIELDS["joint_pos"]], poses.NOMINAL.joints, atol=1e-6)


def test_gravity_on_the_back_and_sides(make_env) -> None:
    env = make_env("fall-recovery", init_joint_noise=0.0)
    g = layout.FIELDS["gravity"]
    expected = {"supine": [0, 0, 1], "left-side": [0, 1, 0], "right-side": [0, -1, 0]}
    for pose, vec in expected.items():
        obs, _ = env.reset(seed=0, options={"pose": pose, "yaw": 0.0})
        np.testing.assert_allclose(obs[g], vec, atol=1e-6, err_msg=pose)


def test_phase_and_goal_fields(make_env) -> None:
    env = make_env("target-following", init_joint_noise=0.0)
    obs, _ = env.reset(seed=0, options={"pose": "gait", "phase": 0.25, "yaw": 0.0, "goal": (2, 1)})
    np.testing.assert_allclose(obs[layout.FIELDS["phase"]], phase_vector(0.25), atol=1e-6)
    np.testing.assert_allclose(obs[layout.FIELDS["goal"]], [2.0, 1.0], atol=1e-6)
    obs, _ = env.step(np.zeros(12, dtype=np.float32))[:2]
    np.testing.assert_allclose(obs[layout.FIELDS["phase"]], phase_vector(env.phase), atol=1e-6)
    assert env.phase == pytest.approx(0.25 + 0.04 / 0.6)
    obs, _ = env.reset(seed=0, options={"pose": "stand", "yaw": np.pi / 2, "goal": (2, 1)})
    base = env.physics.base_pos()[:2]
    np.testing.assert_allclose(
        obs[layout.FIELDS["goal"]], rot_z(np.pi / 2).T @ (np.array([2.0, 1.0]) - base), atol=1e-5
    )


def test_far_goal_observed_at_most_goal_obs_max_away(make_env) -> None:
    """``env.goal_obs_max_m``: a goal 5 m off (3, 4) is observed 1.5 m off in its direction;
    the goal itself, the desired velocity and the goal reward do not change."""
    env = make_env("target-following", init_joint_noise=0.0, goal_obs_max_m=1.5)
    raw = make_env("target-following", init_joint_noise=0.0)
    opts = {"pose": "stand", "yaw": 0.0, "goal": (3.0, 4.0)}
    obs, _ = env.reset(seed=0, options=opts)
    obs_raw, _ = raw.reset(seed=0, options=opts)
    base = env.physics.base_pos()[:2]
    d = np.array([3.0, 4.0]) - base
    np.testing.assert_allclose(obs[layout.FIELDS["goal"]], 1.5 * d / np.linalg.norm(d), atol=1e-5)
    np.testing.assert_allclose(obs_raw[layout.FIELDS["goal"]], d, atol=1e-5)
    np.testing.assert_allclose(env.desired_velocity(), raw.desired_velocity())
    r, r_raw = env.step(np.zeros(12))[1], raw.step(np.zeros(12))[1]
    assert r == pytest.approx(r_raw)
    env.reset(seed=0, options={**opts, "goal": (0.6, 0.8)})  # 1 m off: as it is
    obs = env.step(np.zeros(12))[0]
    near = np.array([0.6, 0.8]) - env.physics.base_pos()[:2]
    np.testing.assert_allclose(obs[layout.FIELDS["goal"]], near, atol=1e-5)


# --- rewards in the env ----------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
def test_reward_in_unit_interval_and_terms_logged(make_env, task: str) -> None:
    env = make_env(task, episode_s=2.0, terminate_on_body_contact=False, terminate_on_tilt=False)
    weights = TABLE_S4[task]
    for seed in range(3):
        _, rewards, infos = rollout(env, seed, 50)
        assert np.all(rewards >= 0.0) and np.all(rewards <= 1.0), rewards
        for r, info in zip(rewards, infos, strict=True):
            assert not info["diverged"]
            terms = info["reward_terms"]
            assert set(terms) == set(weights)
            assert all(0.0 <= v <= 1.0 for v in terms.values())
            assert r == pytest.approx(sum(weights[k] * v for k, v in terms.items()), rel=1e-12)


# --- poses -----------------------------------------------------------------------------------
@pytest.mark.parametrize("pose", POSE_NAMES)
def test_fall_pose_starts_without_interpenetration(make_env, pose: str) -> None:
    env = make_env("fall-recovery")
    for seed in range(3):
        env.reset(seed=seed, options={"pose": pose})
        d = env.physics.data
        mujoco.mj_collision(env.model, d)
        dist = d.contact.dist[: d.ncon]
        assert np.all(dist >= -1e-3), (pose, dist.min())
        assert poses.lowest_point(env.physics) == pytest.approx(0.002, abs=1e-6)


@pytest.mark.parametrize(
    "pose",
    POSE_NAMES,
)
def test_fall_pose_within_joint_ranges(scene_model, pose: str) -> None:
    m = scene_model
    jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot.JOINT_NAMES]
    lo, hi = m.jnt_range[jid].T
    q = poses.POSES[pose].joints
    assert np.all(q >= lo) and np.all(q <= hi), q


@pytest.mark.parametrize("pose", POSE_NAMES)
def test_fall_pose_settles_under_its_own_references(make_env, pose: str) -> None:
    env = make_env("fall-recovery", episode_s=3.0, init_joint_noise=0.0)
    env.reset(seed=0, options={"pose": pose, "yaw": 0.0})
    p = env.physics
    action = hold_action(poses.POSES[pose].joints)
    for _ in range(env.max_steps):
        obs, r, terminated, truncated, info = env.step(action)
        assert not info["diverged"] and np.isfinite(obs).all() and np.isfinite(r)
    assert truncated and not terminated
    assert np.abs(p.joint_vel()).max() < 0.05
    assert np.abs(p.data.qvel[p.idx.root_qvel : p.idx.root_qvel + 6]).max() < 0.05
    assert 0.05 < p.base_height() < 0.8
    assert p.instability_count() == 0


# --- termination and truncation --------------------------------------------------------------
def test_trotting_ends_on_body_contact(make_env) -> None:
    env = make_env("trotting")
    env.reset(seed=0, options={"pose": "supine"})
    steps = 0
    terminated = False
    while not terminated and steps < 5:
        _, _, terminated, truncated, info = env.step(np.zeros(12, dtype=np.float32))
        steps += 1
    assert terminated and not truncated and steps <= 3
    assert info["body_contact"] and not info["diverged"]


def test_trotting_ends_on_tilt(make_env) -> None:
    # on the back (tilt 180 deg) with the contact criterion off: the tilt criterion ends it
    env = make_env("trotting", terminate_on_body_contact=False)
    env.reset(seed=0, options={"pose": "supine"})
    _, _, terminated, _, info = env.step(hold_action(poses.POSES["supine"].joints))
    assert terminated and info["body_contact"] and not info["diverged"]
    # with both criteria off it runs on
    env = make_env("trotting", terminate_on_body_contact=False, terminate_on_tilt=False)
    env.reset(seed=0, options={"pose": "supine"})
    _, _, terminated, _, _ = env.step(hold_action(poses.POSES["supine"].joints))
    assert not terminated


def test_trotting_gait_start_does_not_end_at_once(make_env) -> None:
    env = make_env("trotting")
    env.reset(seed=0, options={"pose": "gait", "phase": 0.0, "yaw": 0.0})
    _, _, terminated, _, info = env.step(hold_action(env.gait.joint_reference(0.04 / 0.6)))
    assert not terminated and not info["body_contact"]


@pytest.mark.parametrize("pose", ["supine", "left-side", "prone"])
def test_fall_recovery_only_truncates_at_the_time_limit(make_env, pose: str) -> None:
    env = make_env("fall-recovery", episode_s=1.0)
    assert env.max_steps == 25
    env.reset(seed=0, options={"pose": pose})
    actions = random_actions(0, 25)
    for i, a in enumerate(actions, start=1):
        _, _, terminated, truncated, _ = env.step(a)
        assert not terminated
        assert truncated == (i == 25)


def test_truncation_step_count_follows_episode_s(make_env) -> None:
    env = make_env("fall-recovery", episode_s=0.48)
    assert env.max_steps == 12
    env.reset(seed=0, options={"pose": "stand"})
    flags = [env.step(np.zeros(12, dtype=np.float32))[3] for _ in range(12)]
    assert flags == [False] * 11 + [True]


# --- divergence ------------------------------------------------------------------------------
def _corrupt_qvel_1e9(d: mujoco.MjData) -> None:
    d.qvel[:] = 1e9


def _corrupt_force(d: mujoco.MjData) -> None:
    d.qfrc_applied[2] = 1e30


def _corrupt_qpos_nan(d: mujoco.MjData) -> None:
    d.qpos[3] = np.nan


def _corrupt_qvel_nan(d: mujoco.MjData) -> None:
    d.qvel[0] = np.nan


def _corrupt_qvel_1e11(d: mujoco.MjData) -> None:
    d.qvel[:] = 1e11


@pytest.mark.parametrize(
    "corrupt",
    [
        _corrupt_qvel_1e9,
        _corrupt_force,
        _corrupt_qpos_nan,
        _corrupt_qvel_nan,
        _corrupt_qvel_1e11,
    ],
    ids=["qvel-1e9", "force-1e30", "qpos-nan", "qvel-nan", "qvel-1e11"],
)
@pytest.mark.parametrize("task", TASK_NAMES)
def test_divergence_is_caught(make_env, task: str, corrupt, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to ./MUJOCO_LOG.TXT
    env = make_env(task)
    env.reset(seed=0, options={"pose": "stand"})
    corrupt(env.physics.data)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        obs, reward, terminated, truncated, info = env.step(np.zeros(12, dtype=np.float32))
    assert info["diverged"] is True
    assert terminated and not truncated
    assert obs.dtype == np.float32 and np.array_equal(obs, np.zeros(25, dtype=np.float32))
    assert reward == 0.0 and np.isfinite(reward)
    # the env can start again from a clean state
    obs, _ = env.reset(seed=1)
    assert np.isfinite(obs).all()
    _, _, _, _, info = env.step(np.zeros(12, dtype=np.float32))
    assert not info["diverged"]


# --- reset options ---------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASK_NAMES)
@pytest.mark.parametrize("pose", ["stand", "supine", "kneel", "gait"])
def test_reset_pose_and_yaw_honoured(make_env, task: str, pose: str) -> None:
    env = make_env(task, init_joint_noise=0.0)
    _, info = env.reset(seed=0, options={"pose": pose, "yaw": 1.2, "phase": 0.3})
    assert info["pose"] == pose == env.init_pose
    assert env.physics.yaw() == pytest.approx(1.2, abs=1e-9)
    expected = env.gait.joint_reference(0.3) if pose == "gait" else poses.POSES[pose].joints
    np.testing.assert_allclose(env.physics.joint_pos(), expected, atol=1e-9)
    np.testing.assert_allclose(
        env.physics.joint_reference(),
        np.clip(expected, robot.ACTION_LOW, robot.ACTION_HIGH),
        atol=1e-9,
    )


def test_reset_joint_noise_bounded(make_env) -> None:
    env = make_env("fall-recovery", init_joint_noise=0.05)
    for seed in range(5):
        env.reset(seed=seed, options={"pose": "crouch"})
        dq = env.physics.joint_pos() - poses.POSES["crouch"].joints
        assert np.abs(dq).max() <= 0.05 and np.abs(dq).max() > 0.0


def test_reset_unknown_pose_raises(make_env) -> None:
    env = make_env("fall-recovery")
    with pytest.raises(MelaError, match="pose"):
        env.reset(seed=0, options={"pose": "handstand"})


def test_default_inits_per_task(make_env) -> None:
    seen = {}
    for task in TASK_NAMES:
        env = make_env(task)
        seen[task] = {env.reset(seed=s)[1]["pose"] for s in range(40)}
    assert seen["fall-recovery"] == set(POSE_NAMES)
    assert seen["trotting"] == {"gait"}
    assert "gait" in seen["target-following"] and seen["target-following"] & set(POSE_NAMES)


@pytest.mark.parametrize("task", TASK_NAMES)
def test_reset_goal_option_honoured(make_env, task: str) -> None:
    env = make_env(task)
    _, info = env.reset(seed=0, options={"goal": (3.0, -4.0)})
    np.testing.assert_array_equal(env.goal, [3.0, -4.0])
    np.testing.assert_array_equal(info["goal"], [3.0, -4.0])


def test_target_following_goal_within_radius(make_env) -> None:
    env = make_env("target-following")
    distances = []
    for seed in range(200):
        env.reset(seed=seed)
        distances.append(np.linalg.norm(env.goal - env.physics.base_pos()[:2]))
    distances = np.array(distances)
    assert distances.max() <= env.cfg.goal_radius == 6.0
    assert distances.max() > 4.0 and distances.min() < 2.0  # spread over the disc
    env = make_env("target-following", goal_radius=1.0)
    for seed in range(20):
        env.reset(seed=seed)
        assert np.linalg.norm(env.goal - env.physics.base_pos()[:2]) <= 1.0


def test_desired_velocity(make_env) -> None:
    env = make_env("target-following", init_joint_noise=0.0)
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0, "goal": (0.0, 5.0)})
    base = env.physics.base_pos()[:2]
    v = env.desired_velocity()
    u = (np.array([0.0, 5.0]) - base) / np.linalg.norm(np.array([0.0, 5.0]) - base)
    np.testing.assert_allclose(v, [*(0.3 * u), 0.0], atol=1e-9)
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0, "goal": tuple(base + 0.1)})
    np.testing.assert_array_equal(env.desired_velocity(), np.zeros(3))
    env = make_env("trotting")
    env.reset(seed=0, options={"pose": "stand", "yaw": np.pi / 2})
    np.testing.assert_allclose(env.desired_velocity(), [0.0, 0.3, 0.0], atol=1e-9)


def test_moving_goal_moves_at_its_drawn_velocity(make_env) -> None:
    """``goal_motion``: each episode draws a speed in the range and a direction; the goal moves
    by velocity x 40 ms a step; the desired velocity is the goal's plus goal_speed toward it
    (only the goal's within goal_reached); a goal given by the caller does not move."""
    env = make_env("target-following", goal_motion=(0.2, 0.6), goal_speed=0.5, episode_s=2.0)
    speeds = []
    for seed in range(30):
        env.reset(seed=seed)
        speeds.append(np.linalg.norm(env.goal_vel))
    assert 0.2 <= min(speeds) and max(speeds) <= 0.6 and max(speeds) - min(speeds) > 0.2
    env.reset(seed=3)
    g0, vel = env.goal.copy(), env.goal_vel.copy()
    for _ in range(10):
        env.step(np.zeros(12))
    np.testing.assert_allclose(env.goal, g0 + vel * 0.4, atol=1e-12)
    delta = env.goal - env.physics.base_pos()[:2]
    want = vel + 0.5 * delta / np.linalg.norm(delta)
    np.testing.assert_allclose(env.desired_velocity(), [*want, 0.0], atol=1e-12)
    env.goal = env.physics.base_pos()[:2] + 0.1  # within goal_reached: match the goal
    np.testing.assert_allclose(env.desired_velocity(), [*vel, 0.0], atol=1e-12)
    env.reset(seed=3, options={"goal": (1.0, 2.0)})
    np.testing.assert_array_equal(env.goal_vel, [0.0, 0.0])
    env.step(np.zeros(12))
    np.testing.assert_array_equal(env.goal, [1.0, 2.0])
    # the paper's fixed goals draw nothing: the same seed gives the same goal as before
    fixed = make_env("target-following")
    fixed.reset(seed=3)
    np.testing.assert_array_equal(fixed.goal_vel, [0.0, 0.0])
    assert np.linalg.norm(fixed.goal - g0) < 1e-12


def test_heading_hold_goal_ahead_error_and_turning_reference(make_env) -> None:
    """``trot_heading_error_deg`` draws the desired heading within +-30 deg of the trunk's;
    ``trot_goal_m`` puts an observed goal 2 m ahead along it, every step, so the goal field
    reads 2 (cos e, -sin e) for a heading error e; ``gait.heading_gain`` turns the reference
    by -2 e (cut at 0.5), and the joint-reference term scores that reference."""
    from melacli.env.rewards import ALPHA

    env = make_env(
        "trotting",
        trot_goal_m=2.0,
        trot_heading_error_deg=30.0,
        gait={"heading_gain": 2.0},
        init_joint_noise=0.0,
    )
    g = layout.FIELDS["goal"]
    assert env.mask[g].tolist() == [1.0, 1.0]
    errors = []
    for seed in range(20):
        obs, _ = env.reset(seed=seed)
        e = env.heading_error()
        errors.append(e)
        np.testing.assert_allclose(obs[g], [2 * np.cos(e), -2 * np.sin(e)], atol=1e-5)
        v = env.desired_velocity()
        np.testing.assert_allclose(v[:2], 0.3 * np.array([np.cos(env.yaw0), np.sin(env.yaw0)]))
        assert env.reference_turn() == pytest.approx(float(np.clip(-2.0 * e, -0.5, 0.5)))
    assert max(np.abs(errors)) <= np.radians(30.0) and np.ptp(errors) > np.radians(30.0)
    obs, _, _, _, info = env.step(np.zeros(12, np.float32))
    e = env.heading_error()
    np.testing.assert_allclose(obs[g], [2 * np.cos(e), -2 * np.sin(e)], atol=1e-5)
    ref = env.gait.joint_reference(env.phase, env.reference_turn())
    q = env.physics.joint_pos()
    want = np.exp(ALPHA["joint_reference"] * np.sum((ref - q) ** 2))
    assert info["reward_terms"]["joint_reference"] == pytest.approx(want, rel=1e-9)
    # off (the paper): no goal observed, the trunk's heading, a straight reference
    plain = make_env("trotting")
    plain.reset(seed=3)
    assert plain.mask[g].tolist() == [0.0, 0.0] and plain.heading_error() == 0.0
    assert plain.reference_turn() == 0.0
    # target following has its own goal: trot_goal_m does not touch it, and the heading gain
    # turns the reference towards that goal (the bearing), straight within goal_reached
    tf = make_env("target-following", trot_goal_m=2.0, gait={"heading_gain": 2.0})
    tf.reset(seed=3, options={"goal": (4.0, 1.0), "pose": "gait"})
    tf.step(np.zeros(12, np.float32))
    np.testing.assert_array_equal(tf.goal, [4.0, 1.0])
    base = tf.physics.base_pos()
    bearing = np.arctan2(1.0 - base[1], 4.0 - base[0])
    e = math.remainder(tf.physics.yaw() - bearing, 2 * math.pi)
    assert tf.heading_error() == pytest.approx(e, abs=1e-12)
    assert tf.reference_turn() == pytest.approx(float(np.clip(-2.0 * e, -0.5, 0.5)), abs=1e-12)
    tf.goal = base[:2] + np.array([0.0, 0.25])  # 90 deg to the left, but within 0.3 m
    assert tf.heading_error() == 0.0 and tf.reference_turn() == 0.0
    assert make_env("target-following").reference_turn() == 0.0  # the paper: straight


def test_on_the_spot_reference_near_the_goal_or_far_off_its_bearing(make_env) -> None:
    """``gait.spin_rate``: within goal_reached (0.3 m) the reference trots on the spot (stride
    0) turning towards the goal with f = clip(-e / 35 deg, -1, 1): turn 0.5 f, spin 1.2 f; no
    turn within 0.05 m; farther, the full stride with the heading-holding turn. The
    joint-reference term scores that reference."""
    from melacli.env.rewards import ALPHA
    from melacli.env.steering import SPIN_MIN_DIST_M

    env = make_env("target-following", gait={"heading_gain": 2.0, "spin_rate": 1.2})
    env.reset(seed=3, options={"goal": (4.0, 0.0), "pose": "gait", "yaw": 0.0})
    base, yaw = env.physics.base_pos()[:2], env.physics.yaw()
    lim = math.radians(35.0)

    def bearing_error() -> float:
        d = env.goal - base
        return math.remainder(yaw - math.atan2(d[1], d[0]), 2 * math.pi)

    # far and nearly ahead: full stride, the heading-holding turn
    env.goal = base + np.array([3.0, 0.3])
    e = bearing_error()
    assert abs(e) < lim
    assert env.reference_steer() == pytest.approx((1.0, float(np.clip(-2 * e, -0.5, 0.5)), 0.0))
    # far, 90 deg to the left: the full stride turning by differential stride
    env.goal = base + np.array([0.0, 3.0])
    assert env.reference_steer() == pytest.approx((1.0, 0.5, 0.0))
    # 0.25 m away, 90 deg to the left: on the spot, full left turn
    env.goal = base + np.array([0.0, 0.25])
    assert env.reference_steer() == pytest.approx((0.0, 0.5, 1.2))
    # 0.25 m away, 20 deg to the right: on the spot, a partial right turn
    env.goal = base + 0.25 * np.array([math.cos(yaw - 0.35), math.sin(yaw - 0.35)])
    f = -bearing_error() / lim
    assert -1 < f < 0
    assert env.reference_steer() == pytest.approx((0.0, 0.5 * f, 1.2 * f))
    # on the goal: trotting on the spot without turning
    env.goal = base + np.array([0.5 * SPIN_MIN_DIST_M, 0.0])
    assert env.reference_steer() == (0.0, 0.0, 0.0)
    # the joint-reference term scores the steered reference
    env.goal = base + np.array([0.0, 0.25])
    _, _, _, _, info = env.step(np.zeros(12, np.float32))
    stride, turn, spin = env.reference_steer()
    assert stride == 0.0
    ref = env.gait.joint_reference(env.phase, turn, spin, stride)
    want = np.exp(ALPHA["joint_reference"] * np.sum((ref - env.physics.joint_pos()) ** 2))
    assert info["reward_terms"]["joint_reference"] == pytest.approx(want, rel=1e-9)
    # off (the paper) and in trotting: never on the spot
    assert make_env("target-following").reference_steer() == (1.0, 0.0, 0.0)
    trot = make_env("trotting", gait={"spin_rate": 1.2})
    trot.reset(seed=0)
    assert trot.reference_steer() == (1.0, 0.0, 0.0)


def test_yaw_velocity_term_tracks_a_turn_towards_the_goal(make_env) -> None:
    """``yaw_rate_gain`` 2: the yaw-velocity term's target is clip(-2 e, -1.5, 1.5) rad/s for a
    bearing error e, near goals included, 0 on the goal; off (the paper) it is 0."""
    from melacli.env.rewards import ALPHA
    from melacli.env.steering import SPIN_MIN_DIST_M

    env = make_env("target-following", yaw_rate_gain=2.0)
    env.reset(seed=3, options={"goal": (4.0, 0.0), "pose": "gait", "yaw": 0.0})
    base, yaw = env.physics.base_pos()[:2], env.physics.yaw()
    # 0.25 m away (inside goal_reached), 90 deg to the left: the full left rate
    env.goal = base + 0.25 * np.array([math.cos(yaw + math.pi / 2), math.sin(yaw + math.pi / 2)])
    assert env.desired_yaw_rate() == pytest.approx(1.5)
    # 3 m away, 20 deg to the right: -2 x 20 deg, under the cap
    env.goal = base + 3.0 * np.array([math.cos(yaw - 0.35), math.sin(yaw - 0.35)])
    assert env.desired_yaw_rate() == pytest.approx(-0.7, abs=1e-9)
    # on the goal: no turn
    env.goal = base + np.array([0.5 * SPIN_MIN_DIST_M, 0.0])
    assert env.desired_yaw_rate() == 0.0
    # the term scores the yaw rate against that target
    env.goal = base + np.array([0.0, 3.0])
    _, _, _, _, info = env.step(np.zeros(12, np.float32))
    target = env.desired_yaw_rate()
    want = math.exp(ALPHA["yaw_velocity"] * (env.physics.yaw_rate_world() - target) ** 2)
    assert target > 0
    assert info["reward_terms"]["yaw_velocity"] == pytest.approx(want, rel=1e-9)
    # ... with the width of env.yaw_rate_alpha
    wide = make_env("target-following", yaw_rate_gain=2.0, yaw_rate_alpha=-1.0)
    wide.reset(seed=3, options={"goal": (0.0, 3.0), "pose": "gait", "yaw": 0.0})
    _, _, _, _, info = wide.step(np.zeros(12, np.float32))
    err = wide.physics.yaw_rate_world() - wide.desired_yaw_rate()
    assert info["reward_terms"]["yaw_velocity"] == pytest.approx(math.exp(-1.0 * err**2), rel=1e-9)
    assert abs(err) > 0.5  # far enough from the target for the two widths to differ
    # off (the paper): the target is 0, and trotting never has one
    assert make_env("target-following").desired_yaw_rate() == 0.0
    trot = make_env("trotting", yaw_rate_gain=2.0)
    trot.reset(seed=0)
    assert trot.desired_yaw_rate() == 0.0


def test_near_goals_share_and_distance(make_env) -> None:
    """``goal_near_share`` 1: every goal is drawn 0.15-0.3 m from the start, at bearings all
    round; 0.5: about half of them."""
    near = make_env("target-following", goal_near_share=1.0)
    dists, bearings = [], []
    for seed in range(40):
        _, info = near.reset(seed=seed)
        d = info["goal"] - near.physics.base_pos()[:2]
        dists.append(float(np.hypot(*d)))
        bearings.append(math.remainder(math.atan2(d[1], d[0]) - near.physics.yaw(), 2 * math.pi))
    assert min(dists) >= 0.15 - 1e-9 and max(dists) <= 0.3 + 1e-9
    assert min(bearings) < -2.0 and max(bearings) > 2.0
    half = make_env("target-following", goal_near_share=0.5)
    close = [
        np.hypot(*(half.reset(seed=s)[1]["goal"] - half.physics.base_pos()[:2])) <= 0.3
        for s in range(200)
    ]
    assert 0.35 < np.mean(close) < 0.65


def test_near_goal_episodes_start_standing(make_env) -> None:
    """``goal_near_stand`` 1: every episode that would start trotting towards a near goal
    starts standing still in the nominal pose instead; fall starts keep their pose, far goals
    their trot, and share 0 draws nothing (the same goals and starts as before)."""
    env = make_env("target-following", goal_near_share=1.0, goal_near_stand=1.0)
    starts = set()
    for seed in range(30):
        _, info = env.reset(seed=seed)
        starts.add(info["pose"])
        assert info["pose"] != "gait"
        if info["pose"] == "stand":
            assert np.abs(env.physics.data.qvel).max() == 0.0
            gap = info["goal"] - env.physics.base_pos()[:2]
            assert float(np.hypot(*gap)) <= 0.3 + 1e-9
    assert "stand" in starts and len(starts) > 2  # fall poses are still drawn
    far = make_env("target-following", goal_near_stand=1.0)
    assert "gait" in {far.reset(seed=s)[1]["pose"] for s in range(20)}
    off = make_env("target-following", goal_near_share=1.0)
    on = make_env("target-following", goal_near_share=1.0, goal_near_stand=0.0)
    for seed in range(5):
        a, b = off.reset(seed=seed), on.reset(seed=seed)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1]["goal"], b[1]["goal"])


def test_near_goal_switches_once(make_env) -> None:
    """``goal_near_switch`` 1: a near goal stays until the drawn switch step, then jumps to a
    point goal_near_m from the trunk, once; the switch survives get_state / set_state, and far
    goals never switch."""
    cfg = {"goal_near_share": 1.0, "goal_near_switch": 1.0, "goal_near_switch_s": (0.4, 0.4)}
    env = make_env("target-following", **cfg)
    twin = make_env("target-following", **cfg)
    zero = np.zeros(12)
    for seed in range(3):
        _, info = env.reset(seed=seed, options={"pose": "stand"})
        first = info["goal"].copy()
        assert env.goal_switch[0] == 10  # 0.4 s at 25 Hz
        for k in range(1, 11):
            if k == 5:
                twin.reset(seed=99)
                twin.set_state(env.get_state())
            env.step(zero)
            if k < 10:
                np.testing.assert_array_equal(env.goal, first)
        gap = env.goal - env.physics.base_pos()[:2]
        assert 0.15 - 1e-9 <= float(np.hypot(*gap)) <= 0.3 + 1e-9
        assert not np.array_equal(env.goal, first) and np.isnan(env.goal_switch).all()
        for _ in range(6):  # steps 5-10, as env took after the snapshot
            twin.step(zero)
        np.testing.assert_array_equal(twin.goal, env.goal)  # restored mid-way, same switch
        moved = env.goal.copy()
        for _ in range(15):
            env.step(zero)
        np.testing.assert_array_equal(env.goal, moved)
    far = make_env("target-following", goal_near_switch=1.0)
    for seed in range(5):
        far.reset(seed=seed)
        assert np.isnan(far.goal_switch).all()


def test_goal_motion_range_is_checked() -> None:
    from melacli.env.config import EnvConfig

    with pytest.raises(ValueError, match="goal_motion"):
        EnvConfig.model_validate({"task": "target-following", "goal_motion": (0.5, 0.2)})
