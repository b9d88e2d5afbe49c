"""The left/right mirror (melacli.env.symmetry): its maps, the reference gait, the physics and the
learner's batch augmentation (sac.mirror)."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

from melacli.env import layout, robot, symmetry
from melacli.env.config import ActionConfig, GaitConfig
from melacli.env.control import ActionMap
from melacli.env.gait import ReferenceGait
from melacli.env.tasks import TASKS
from melacli.train.augment import Mirror


def test_the_maps_are_involutions_with_hand_checked_entries() -> None:
    x = np.arange(layout.OBS_DIM, dtype=np.float64) + 1.0
    m = symmetry.mirror_obs(x)
    np.testing.assert_array_equal(symmetry.mirror_obs(m), x)
    # FL_HipX (entry 0) takes minus FR_HipX (entry 3); FL_Knee (2) takes FR_Knee (5)
    assert m[0] == -4.0 and m[2] == 6.0 and m[3] == -1.0
    # hind legs: HL_HipY (7) <-> HR_HipY (10)
    assert m[7] == 11.0 and m[10] == 8.0
    g, w, v = (layout.FIELDS[f].start for f in ("gravity", "ang_vel", "lin_vel"))
    np.testing.assert_array_equal(m[g : g + 3], [x[g], -x[g + 1], x[g + 2]])
    np.testing.assert_array_equal(m[w : w + 3], [-x[w], x[w + 1], -x[w + 2]])
    np.testing.assert_array_equal(m[v : v + 3], [x[v], -x[v + 1], x[v + 2]])
    ph, gl = layout.FIELDS["phase"].start, layout.FIELDS["goal"].start
    np.testing.assert_array_equal(m[ph : ph + 2], -x[ph : ph + 2])
    np.testing.assert_array_equal(m[gl : gl + 2], [x[gl], -x[gl + 1]])
    a = np.linspace(-1, 1, 12)
    np.testing.assert_array_equal(symmetry.mirror_action(symmetry.mirror_action(a)), a)


@pytest.mark.parametrize("mapping", ["joint-range", "stance-box"])
def test_mirrored_actions_command_mirrored_joint_references(mapping: str) -> None:
    amap = ActionMap.from_config(ActionConfig(mapping=mapping))
    a = np.random.default_rng(0).uniform(-1, 1, (20, 12))
    q = np.array([amap.to_reference(r) for r in a])
    qm = np.array([amap.to_reference(r) for r in symmetry.mirror_action(a)])
    np.testing.assert_allclose(qm, symmetry.mirror_action(q), atol=1e-12)


def test_the_reference_trot_mirrors_onto_itself_half_a_period_later() -> None:
    gait = ReferenceGait(GaitConfig())
    for phase in np.linspace(0, 1, 17, endpoint=False):
        q = gait.joint_reference(float(phase))
        q_half = gait.joint_reference(float((phase + 0.5) % 1.0))
        np.testing.assert_allclose(symmetry.mirror_action(q), q_half, atol=1e-12)


def _mirror_env_state(env, state: dict) -> None:  # type: ignore[no-untyped-def]
    """Put ``env`` (the same task) in the mirror image of ``state``."""
    env.set_state(state)
    p = env.physics
    d, idx = p.data, p.idx
    r, rv = idx.root_qpos, idx.root_qvel
    d.qpos[r + 1] *= -1.0  # y
    d.qpos[r + 4] *= -1.0  # quaternion x
    d.qpos[r + 6] *= -1.0  # quaternion z
    d.qvel[rv + 1] *= -1.0  # vy
    d.qvel[rv + 3] *= -1.0  # wx
    d.qvel[rv + 5] *= -1.0  # wz
    for arr, ix in ((d.qpos, idx.qpos_joints), (d.qvel, idx.qvel_joints)):
        arr[ix] = symmetry.mirror_action(arr[ix].copy())
    d.qacc_warmstart[:] = 0.0
    d.ctrl[idx.actuators] = symmetry.mirror_action(d.ctrl[idx.actuators].copy())
    if d.act.size:
        d.act[idx.actuators] = symmetry.mirror_action(d.act[idx.actuators].copy())
    env.filter._x = symmetry.mirror_action(env.filter._x)
    env.filter._y = symmetry.mirror_action(env.filter._y)
    env.phase0 = (env.phase0 + 0.5) % 1.0
    env.yaw0 = -env.yaw0
    env.goal = env.goal * np.array([1.0, -1.0])
    mujoco.mj_forward(env.model, d)


HEADING_HOLD = {"trot_goal_m": 2.0, "trot_heading_error_deg": 30.0, "gait": {"heading_gain": 2.0}}


@pytest.mark.parametrize(
    ("task", "config"),
    [
        ("trotting", None),
        ("target-following", None),
        ("trotting", HEADING_HOLD),
        ("target-following", {"gait": {"heading_gain": 2.0}}),
    ],
)
def test_the_physics_and_reward_are_mirror_symmetric(task: str, config: dict | None) -> None:
    """From a state and its mirror image, mirrored actions give mirrored observations and the
    same rewards, step after step (also with the heading hold: goal ahead, turning reference)."""
    from melacli.env.locomotion import LocomotionEnv

    a_env = LocomotionEnv(task, config) if config else gym.make(TASKS[task].env_id).unwrapped
    b_env = LocomotionEnv(task, config) if config else gym.make(TASKS[task].env_id).unwrapped
    obs, _ = a_env.reset(seed=3)
    b_env.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(5):  # leave the reset's exact reference state
        obs, *_ = a_env.step(rng.uniform(-0.3, 0.3, 12))
    a_env.physics.data.qacc_warmstart[:] = 0.0
    _mirror_env_state(b_env, a_env.get_state())
    np.testing.assert_allclose(b_env._observation(), symmetry.mirror_obs(obs), atol=1e-6)
    for _ in range(10):
        act = rng.uniform(-0.3, 0.3, 12)
        oa, ra, ta, *_ = a_env.step(act)
        ob, rb, tb, *_ = b_env.step(symmetry.mirror_action(act))
        np.testing.assert_allclose(ob, symmetry.mirror_obs(oa), atol=1e-5)
        assert rb == pytest.approx(ra, abs=1e-9) and ta == tb


def test_the_batch_mirror_replaces_the_drawn_share_of_rows() -> None:
    g = torch.Generator().manual_seed(0)
    batch = {
        "obs": torch.randn(1000, layout.OBS_DIM, generator=g),
        "next_obs": torch.randn(1000, layout.OBS_DIM, generator=g),
        "action": torch.rand(1000, 12, generator=g) * 2 - 1,
        "reward": torch.rand(1000, generator=g),
        "done": torch.zeros(1000),
    }
    before = {k: v.clone() for k, v in batch.items()}
    out = Mirror(0.5)(batch, np.random.default_rng(0))
    flipped = ~torch.isclose(out["obs"], before["obs"]).all(1)
    assert 400 < int(flipped.sum()) < 600
    rows = flipped.nonzero().flatten().numpy()
    np.testing.assert_allclose(
        out["obs"][rows].numpy(), symmetry.mirror_obs(before["obs"][rows].numpy()), atol=1e-6
    )
    np.testing.assert_allclose(
        out["next_obs"][rows].numpy(),
        symmetry.mirror_obs(before["next_obs"][rows].numpy()),
        atol=1e-6,
    )
    np.testing.assert_allclose(
        out["action"][rows].numpy(),
        symmetry.mirror_action(before["action"][rows].numpy()),
        atol=1e-6,
    )
    keep = (~flipped).nonzero().flatten()
    torch.testing.assert_close(out["action"][keep], before["action"][keep])
    torch.testing.assert_close(out["reward"], before["reward"])
    assert robot.LEGS == ("FL", "FR", "HL", "HR")  # the swap table's assumption


def _set_yaw_and_velocity(env, yaw: float, speed: float) -> None:  # type: ignore[no-untyped-def]
    """Turn the trunk to ``yaw`` (rad) and move it at ``speed`` (m/s) along its own x axis."""
    p = env.physics
    d, r, rv = p.data, p.idx.root_qpos, p.idx.root_qvel
    d.qpos[r + 3 : r + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    d.qvel[rv : rv + 3] = [speed * np.cos(yaw), speed * np.sin(yaw), 0.0]
    mujoco.mj_forward(env.model, d)


@pytest.mark.parametrize("frame", ["heading", "command"])
def test_the_velocity_frame_shows_a_heading_error_only_in_the_command_frame(frame: str) -> None:
    """Trotting wants 0.3 m/s along the heading at reset (yaw 0). A trunk turned 0.4 rad away
    and moving along itself: the heading frame sees (v, 0) as if nothing were wrong, the
    command frame (v cos 0.4, v sin 0.4), the sideways part of the error."""
    from melacli.env.locomotion import LocomotionEnv

    env = LocomotionEnv("trotting", {"lin_vel_frame": frame})
    env.reset(seed=0, options={"yaw": 0.0})
    _set_yaw_and_velocity(env, 0.4, 0.3)
    lv = env._observation()[layout.FIELDS["lin_vel"]]
    want = [0.3, 0.0] if frame == "heading" else [0.3 * np.cos(0.4), 0.3 * np.sin(0.4)]
    np.testing.assert_allclose(lv[:2], want, atol=1e-6)
    assert env.lin_vel_frame == frame


def test_the_command_frame_of_target_following_points_at_the_goal() -> None:
    from melacli.env.locomotion import LocomotionEnv

    env = LocomotionEnv("target-following", {"lin_vel_frame": "command"})
    env.reset(seed=0, options={"pose": "gait", "yaw": 0.0, "goal": [0.0, 3.0]})
    _set_yaw_and_velocity(env, 0.0, 0.3)  # facing +x; the goal is to the left (+y)
    base = env.physics.base_pos()[:2]
    bearing = np.arctan2(3.0 - base[1], 0.0 - base[0])
    lv = env._observation()[layout.FIELDS["lin_vel"]]
    want = [0.3 * np.cos(-bearing), 0.3 * np.sin(-bearing)]
    np.testing.assert_allclose(lv[:2], want, atol=1e-6)
    assert lv[1] < -0.25  # moving across the goal direction, to its right
    env.goal = env.physics.base_pos()[:2].copy()  # goal reached: nothing desired
    lv = env._observation()[layout.FIELDS["lin_vel"]]
    np.testing.assert_allclose(lv[:2], [0.3, 0.0], atol=1e-6)  # the heading frame
