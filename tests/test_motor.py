"""The motor models of ``env.motor``: the envelope's hand-computed bounds and that the physics
keeps to them."""

from __future__ import annotations

import numpy as np
import pytest

from melacli.env import robot
from melacli.env.locomotion import LocomotionEnv
from melacli.env.motor import envelope_limits
from melacli.eval.scenarios import get_scenario


def test_envelope_bounds_match_hand_computed_values() -> None:
    peak = np.array([75.0, 110.0])
    slope = np.array([25.0 / 6.0, 45.0 / 6.0])  # rated torque / (19 - 13 rad/s)
    w0 = np.array([19.0, 19.0])
    # at rest: the line gives 79.2 / 142.5 Nm, cut at the peak
    low, high = envelope_limits(np.zeros(2), peak, slope, w0)
    np.testing.assert_allclose(high, [75.0, 110.0])
    np.testing.assert_allclose(low, [-75.0, -110.0])
    # at +10 rad/s: driving 25/6 * 9 = 37.5 Nm (hip), 45/6 * 9 = 67.5 (knee); braking at peak
    low, high = envelope_limits(np.array([10.0, 10.0]), peak, slope, w0)
    np.testing.assert_allclose(high, [37.5, 67.5])
    np.testing.assert_allclose(low, [-75.0, -110.0])
    # at -13 rad/s (rated speed backwards): the rated torque is left for driving
    low, high = envelope_limits(np.array([-13.0, -13.0]), peak, slope, w0)
    np.testing.assert_allclose(low, [-25.0, -45.0])
    np.testing.assert_allclose(high, [75.0, 110.0])
    # past the no-load speed a joint can only brake
    low, high = envelope_limits(np.array([25.0, 25.0]), peak, slope, w0)
    assert np.all(high < 0) and np.all(low <= high)


def test_robot_tables_give_the_documented_envelope() -> None:
    env = LocomotionEnv("fall-recovery", {"motor": {"model": "envelope"}})
    m = env.motor
    np.testing.assert_allclose(m.peak, robot.TORQUE_LIMIT)
    np.testing.assert_allclose(m.slope[:3], [25 / 6, 25 / 6, 45 / 6])
    np.testing.assert_allclose(m.no_load, 19.0)


def test_physics_torques_stay_inside_the_envelope_and_peak_model_is_unchanged() -> None:
    """A fast stand-up from the back: under the envelope every substep's torque is within the
    bounds at the speed of its last clamp update; the peak model keeps the MJCF's clamp."""
    for kind in ("peak", "envelope"):
        env = LocomotionEnv(
            "fall-recovery",
            {"motor": {"model": kind, "update_ms": 1}, "terminate_on_body_contact": False},
        )
        env.reset(seed=2, options={"pose": "supine", "yaw": 0.0})
        rng = np.random.default_rng(0)
        vmax = 0.0
        for _ in range(40):
            env.step(rng.uniform(-1, 1, 12))
            v, tau = env.physics.joint_vel(), env.physics.joint_torque()
            vmax = max(vmax, float(np.abs(v).max()))
            # the clamp set before the last 1 ms step (from the speed then) holds the torque
            low = env.model.actuator_forcerange[env.physics.idx.actuators, 0]
            high = env.model.actuator_forcerange[env.physics.idx.actuators, 1]
            assert np.all(tau <= high + 1e-9) and np.all(tau >= low - 1e-9)
            if kind == "peak":
                np.testing.assert_allclose(high, robot.TORQUE_LIMIT)
        assert vmax > 5.0  # the random actions moved the joints fast enough to matter


def test_scenarios_take_the_motor_model() -> None:
    sc = get_scenario("fall-poses")
    assert sc.env_config(sc.params(["motor=envelope"]))["motor"] == {"model": "envelope"}
    with pytest.raises(Exception, match="motor"):
        sc.params(["motor=magic"])
