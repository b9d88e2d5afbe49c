"""The action mapping, the trunk-contact termination, the stride gain and old-config upgrades."""

from __future__ import annotations

import numpy as np
import pytest

from melacli.env import robot
from melacli.env.config import ActionConfig, EnvConfig, upgrade_env_dict
from melacli.env.control import ActionMap
from melacli.env.gait import ReferenceGait
from melacli.env.locomotion import LocomotionEnv


def test_joint_range_map_is_the_robot_map() -> None:
    amap = ActionMap.from_config({"mapping": "joint-range"})
    a = np.linspace(-1, 1, 12)
    np.testing.assert_allclose(amap.to_reference(a), robot.action_to_reference(a), atol=1e-15)
    np.testing.assert_allclose(
        amap.to_action(robot.STANCE), robot.reference_to_action(robot.STANCE)
    )


def test_stance_box_is_centred_on_the_stance_and_cut_to_the_joint_bounds() -> None:
    amap = ActionMap.from_config(ActionConfig(mapping="stance-box", box_rad=(0.3, 0.6, 0.6)))
    # hand-computed: hip roll 0 +- 0.3, hip pitch -0.8 +- 0.6, knee 1.6 +- 0.6 (all inside)
    np.testing.assert_allclose(amap.low[:3], [-0.3, -1.4, 1.0])
    np.testing.assert_allclose(amap.high[:3], [0.3, -0.2, 2.2])
    np.testing.assert_allclose(amap.to_reference(np.zeros(12)), robot.STANCE, atol=1e-12)
    wide = ActionMap.from_config(ActionConfig(mapping="stance-box", box_rad=(3.0, 3.0, 3.0)))
    np.testing.assert_allclose(wide.low, robot.ACTION_LOW)
    np.testing.assert_allclose(wide.high, robot.ACTION_HIGH)
    a = np.random.default_rng(0).uniform(-1, 1, 12)
    np.testing.assert_allclose(amap.to_action(amap.to_reference(a)), a, atol=1e-12)


def test_default_mapping_is_the_joint_range() -> None:
    amap = ActionMap.from_config(None)
    assert amap.mapping == "joint-range"
    np.testing.assert_allclose(amap.low, robot.ACTION_LOW)
    np.testing.assert_allclose(amap.high, robot.ACTION_HIGH)


def test_default_box_lies_inside_the_joint_bounds() -> None:
    amap = ActionMap.from_config({"mapping": "stance-box"})
    assert amap.mapping == "stance-box"
    assert np.all(amap.low >= robot.ACTION_LOW) and np.all(amap.high <= robot.ACTION_HIGH)
    assert np.all(amap.high > amap.low)


def test_box_half_width_must_be_positive() -> None:
    with pytest.raises(ValueError, match="half-width"):
        ActionConfig(box_rad=(0.0, 0.5, 0.5))


def test_zero_action_holds_the_stance_in_a_stance_box_env() -> None:
    env = LocomotionEnv(
        "fall-recovery",
        {"init_joint_noise": 0.0, "episode_s": 2.0, "action": {"mapping": "stance-box"}},
    )
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0})
    for _ in range(50):
        env.step(np.zeros(12, np.float32))
    np.testing.assert_allclose(env.physics.joint_reference(), robot.STANCE, atol=1e-3)
    assert env.physics.base_height() > 0.4


def test_upgrade_gives_old_configs_their_old_meaning() -> None:
    old = {"task": "trotting", "gait": {"period_s": 0.6}}
    up = upgrade_env_dict(old)
    assert up["action"] == {"mapping": "joint-range"}
    assert up["termination_contact"] == "non-foot"
    assert up["trot_heading"] == "current"
    assert up["gait"] == {"period_s": 0.6, "stride_gain": 1.0}
    assert old == {"task": "trotting", "gait": {"period_s": 0.6}}  # not modified
    new = {
        "action": {"mapping": "stance-box"},
        "termination_contact": "trunk",
        "trot_heading": "initial",
        "gait": {"stride_gain": 1.7},
    }
    assert upgrade_env_dict(new) == new
    EnvConfig.model_validate(up)  # still a valid config


def test_stride_gain_scales_the_step_length() -> None:
    from melacli.env.config import GaitConfig

    a = ReferenceGait(GaitConfig(stride_gain=1.0))
    b = ReferenceGait(GaitConfig(stride_gain=2.0))
    assert b.step_length == pytest.approx(2 * a.step_length)
    assert a.step_length == pytest.approx(0.3 * 0.6 / 2)


def test_trunk_geoms_are_told_apart_from_leg_geoms() -> None:
    import mujoco

    env = LocomotionEnv("trotting")
    m, code = env.model, env.physics._geom_code
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
    assert code[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "trunk_geom")] == 5
    for leg in robot.LEGS:
        for part in ("hip_geom", "thigh_geom", "shank_geom"):
            assert code[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_{part}")] == 4
    assert sorted(code[g] for g in env.physics.idx.foot_geoms) == [0, 1, 2, 3]
    assert all(c == -1 for g, c in enumerate(code) if not env.physics.idx.robot_geom_mask[g]), [
        name(g) for g, c in enumerate(code) if c == -1 and env.physics.idx.robot_geom_mask[g]
    ]


@pytest.mark.parametrize("mode", ["trunk", "non-foot"])
def test_lying_on_the_back_ends_a_trotting_episode_in_both_modes(mode: str) -> None:
    env = LocomotionEnv(
        "trotting",
        {"termination_contact": mode, "init_joint_noise": 0.0, "terminate_on_tilt": False},
    )
    env.reset(seed=0, options={"pose": "supine", "yaw": 0.0})
    for _ in range(25):
        _, _, terminated, _, info = env.step(np.zeros(12, np.float32))
        _, body, trunk = env.physics.contacts_with_trunk()
        assert info["body_contact"] == body
        assert terminated == (trunk if mode == "trunk" else body)
        if terminated:
            break
    assert terminated and trunk


@pytest.mark.parametrize("heading", ["initial", "current"])
def test_trot_velocity_target_follows_the_chosen_heading(heading: str) -> None:
    """Turn the robot by 30 deg after reset: the desired velocity keeps the reset heading
    (initial) or turns with the robot (current)."""
    from melacli.env.poses import place

    env = LocomotionEnv("trotting", {"trot_heading": heading, "init_joint_noise": 0.0})
    env.reset(seed=0, options={"yaw": 0.0})
    place(env.physics, env.physics.joint_pos(), 0.0, 0.0, np.radians(30))
    import mujoco

    mujoco.mj_forward(env.model, env.physics.data)
    v = env.desired_velocity()
    yaw = 0.0 if heading == "initial" else np.radians(30)
    np.testing.assert_allclose(v, [0.3 * np.cos(yaw), 0.3 * np.sin(yaw), 0.0], atol=1e-9)
    env.yaw0 = 1.0
    st = env.get_state()
    env.yaw0 = 0.0
    env.set_state(st)
    assert env.yaw0 == 1.0  # part of the exact-resume state


def test_an_unreachable_target_entropy_is_refused() -> None:
    """With sigma capped at 0.06 the entropy is at most 12 * (ln 0.06 + 1.419) = -16.7 nats: the
    default target (-12) can never be met and the temperature would grow without bound."""
    from melacli.train.sac import SACConfig

    with pytest.raises(ValueError, match="unreachable"):
        SACConfig(log_std_min=-3.9, log_std_max=-2.8)
    SACConfig(log_std_min=-3.9, log_std_max=-2.8, target_entropy=-24.0)
    SACConfig()  # the paper's bounds (sigma 0.2-0.5) reach -12


def test_cotrain_refuses_experts_that_observed_another_velocity_frame(tmp_path) -> None:
    """Blending parameters of experts that read lin_vel in another frame than the co-training
    env would feed them the wrong numbers: a one-line error naming the key and the fix; an
    expert that never observed the velocity (fall recovery) is accepted."""
    from melacli.errors import MelaError
    from melacli.train.runconfig import load_run_config
    from melacli.train.stages import check_action_map

    cfg = load_run_config("cotrain", "quick", ["env.lin_vel_frame=command"])
    trot = {"meta": {"task": "trotting"}, "config": {"env": {"task": "trotting"}}}
    with pytest.raises(MelaError, match=r"env\.lin_vel_frame: .*'heading' frame.*command"):
        check_action_map("trotting", tmp_path / "t.pt", trot, cfg)
    trot["meta"]["observation"] = {"lin_vel_frame": "command"}
    check_action_map("trotting", tmp_path / "t.pt", trot, cfg)  # the same frame: fine
    fall = {"meta": {"task": "fall-recovery"}, "config": {"env": {"task": "fall-recovery"}}}
    check_action_map("fall-recovery", tmp_path / "f.pt", fall, cfg)
