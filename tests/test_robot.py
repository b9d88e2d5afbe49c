"""The Jueying MJCF against table S2/S6 and the authors' logs; stance; keyframes."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from melacli.env import poses, robot
from melacli.env.keyframes import keyframe_states
from melacli.env.physics import Physics


def _id(m: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    i = mujoco.mj_name2id(m, kind, name)
    assert i >= 0, f"{name} missing from the MJCF"
    return i


def test_total_mass_is_40_kg(scene_model: mujoco.MjModel) -> None:
    assert float(scene_model.body_mass.sum()) == pytest.approx(robot.TOTAL_MASS, abs=1e-6)


@pytest.mark.parametrize("leg", robot.LEGS)
def test_link_lengths_of_table_s2(scene_model: mujoco.MjModel, leg: str) -> None:
    m = scene_model
    shank = _id(m, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_shank")
    foot = _id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
    site = _id(m, mujoco.mjtObj.mjOBJ_SITE, f"{leg}_foot_site")
    # thigh: hip-pitch axis (thigh body origin) to the knee (shank body origin)
    assert np.linalg.norm(m.body_pos[shank]) == pytest.approx(robot.UPPER_LEG, abs=1e-9)
    assert robot.UPPER_LEG == 0.33
    # shank: knee to the foot centre
    assert m.geom_bodyid[foot] == shank
    assert np.linalg.norm(m.geom_pos[foot]) == pytest.approx(robot.LOWER_LEG, abs=1e-9)
    assert np.linalg.norm(m.site_pos[site]) == pytest.approx(robot.LOWER_LEG, abs=1e-9)
    assert robot.LOWER_LEG == 0.34


def test_trunk_box_is_the_body_size_of_table_s2(scene_model: mujoco.MjModel) -> None:
    g = _id(scene_model, mujoco.mjtObj.mjOBJ_GEOM, "trunk_geom")
    np.testing.assert_allclose(2 * scene_model.geom_size[g], robot.BODY_SIZE, atol=1e-9)


def test_joint_ranges_of_table_s2(scene_model: mujoco.MjModel) -> None:
    m = scene_model
    for name in robot.JOINT_NAMES:
        j = _id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        kind = name.split("_")[1]
        assert m.jnt_limited[j]
        np.testing.assert_allclose(
            m.jnt_range[j], np.deg2rad(robot.JOINT_RANGE_DEG[kind]), atol=1e-4, err_msg=name
        )
    assert robot.JOINT_RANGE_DEG == {
        "HipX": (-25.0, 25.0),
        "HipY": (-159.0, 29.0),
        "Knee": (37.0, 164.0),
    }


def test_actuators_are_the_pd_servo_of_table_s6(scene_model: mujoco.MjModel) -> None:
    m = scene_model
    assert m.nu == 12 and m.na == 12
    for i, name in enumerate(robot.JOINT_NAMES):
        a = _id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert a == i, "actuators must be in JOINT_NAMES order"
        assert m.actuator_trnid[a, 0] == _id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert m.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_INTEGRATOR
        assert m.actuator_gainprm[a, 0] == robot.KP
        np.testing.assert_array_equal(m.actuator_biasprm[a, :3], [0.0, -robot.KP, -robot.KD])
        # torque clamp = peak torque, reference clamp = action bounds, rate clamp = rated speed
        assert m.actuator_forcelimited[a] and m.actuator_actlimited[a]
        np.testing.assert_array_equal(
            m.actuator_forcerange[a], [-robot.TORQUE_LIMIT[i], robot.TORQUE_LIMIT[i]]
        )
        np.testing.assert_allclose(
            m.actuator_actrange[a], [robot.ACTION_LOW[i], robot.ACTION_HIGH[i]], atol=0
        )
        np.testing.assert_array_equal(
            m.actuator_ctrlrange[a], [-robot.SPEED_LIMIT[i], robot.SPEED_LIMIT[i]]
        )


def test_peak_torques_and_speeds_of_table_s2() -> None:
    assert robot.PEAK_TORQUE == {"HipX": 75.0, "HipY": 75.0, "Knee": 110.0}
    assert robot.RATED_SPEED == {"HipX": 13.0, "HipY": 13.0, "Knee": 13.0}
    assert (robot.KP, robot.KD) == (700.0, 10.0)


def test_solver_settings(scene_model: mujoco.MjModel) -> None:
    m = scene_model
    assert m.opt.timestep == 0.001
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL


def test_collision_bits_no_self_collision(scene_model: mujoco.MjModel) -> None:
    m = scene_model
    trunk = _id(m, mujoco.mjtObj.mjOBJ_BODY, robot.TRUNK_BODY)
    rob = m.body_rootid[m.geom_bodyid] == trunk
    assert rob.sum() == 1 + 4 * 4  # trunk box + (hip, thigh, shank, foot) per leg
    for g in np.flatnonzero(rob):
        assert (m.geom_contype[g], m.geom_conaffinity[g]) == (1, 2)
    for g in np.flatnonzero(~rob):
        assert (m.geom_contype[g], m.geom_conaffinity[g]) == (2, 3)
    # robot-robot pairs never collide, robot-world and world-world pairs do
    assert not (1 & 2) and (1 & 3) and (2 & 2)


def test_action_mapping_round_trip() -> None:
    a = np.linspace(-1.0, 1.0, 12)
    np.testing.assert_allclose(robot.reference_to_action(robot.action_to_reference(a)), a)
    lo, hi = robot.ACTION_LOW, robot.ACTION_HIGH
    np.testing.assert_allclose(robot.action_to_reference(-np.ones(12)), lo, atol=1e-12)
    np.testing.assert_allclose(robot.action_to_reference(np.ones(12)), hi, atol=1e-12)
    np.testing.assert_allclose(robot.action_to_reference(5 * np.ones(12)), hi, atol=1e-12)


def test_nominal_stance_holds_still_for_5_s(make_env) -> None:
    env = make_env("fall-recovery", episode_s=5.0, init_joint_noise=0.0)
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0})
    p = env.physics
    h0, xy0 = p.base_height(), p.base_pos()[:2]
    action = env.action_map.to_action(poses.NOMINAL.joints).astype(np.float32)
    heights = []
    for _ in range(env.max_steps):
        env.step(action)
        heights.append(p.base_height())
    assert abs(p.base_height() - h0) < 0.02, (h0, p.base_height())
    assert np.ptp(heights[-50:]) < 1e-3, "still moving after 3 s"
    assert np.linalg.norm(p.base_pos()[:2] - xy0) < 0.03
    assert abs(p.yaw()) < 0.01
    assert np.degrees(p.tilt()) < 2.0
    feet, body = p.contacts()
    assert feet.all() and not body
    assert np.abs(p.joint_vel()).max() < 0.01


def test_scene_keyframes_match_the_generator(scene_model: mujoco.MjModel) -> None:
    m = scene_model
    expected = keyframe_states(mujoco.MjModel.from_xml_path(str(robot.scene_path())))
    names = [m.key(i).name for i in range(m.nkey)]
    assert names == [p.name for p in poses.FALL_POSES]
    for name, s in expected.items():
        k = m.key(name)
        np.testing.assert_allclose(k.qpos, s["qpos"], atol=1e-4, err_msg=name)
        np.testing.assert_allclose(k.act, s["act"], atol=1e-4, err_msg=name)
        np.testing.assert_allclose(k.ctrl, s["ctrl"], atol=1e-4, err_msg=name)


def test_keyframes_are_poses_at_yaw_0_with_clipped_references(scene_model) -> None:
    m = scene_model
    physics = Physics(m, mujoco.MjData(m))
    for pose in poses.FALL_POSES:
        k = m.key(pose.name)
        np.testing.assert_allclose(k.qpos[physics.idx.qpos_joints], pose.joints, atol=1e-6)
        np.testing.assert_allclose(
            k.act, np.clip(pose.joints, robot.ACTION_LOW, robot.ACTION_HIGH), atol=1e-6
        )
        np.testing.assert_allclose(
            k.qpos[3:7], poses.rpy_to_quat(pose.roll, pose.pitch, 0.0), atol=1e-6
        )
        mujoco.mj_resetDataKeyframe(m, physics.data, m.key(pose.name).id)
        mujoco.mj_forward(m, physics.data)
        assert poses.lowest_point(physics) == pytest.approx(0.002, abs=1e-4), pose.name
