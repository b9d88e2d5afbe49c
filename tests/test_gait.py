"""The reference diagonal trot and the leg kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from melacli.env import robot
from melacli.env.config import GaitConfig
from melacli.env.gait import PAIR_OFFSET, ReferenceGait, leg_fk, leg_ik, phase_vector

PHASES = np.linspace(0.0, 1.0, 240, endpoint=False)
FL, FR, HL, HR = (slice(3 * i, 3 * i + 3) for i in range(4))


@pytest.fixture
def gait() -> ReferenceGait:
    return ReferenceGait(GaitConfig())


def test_leg_ik_inverts_leg_fk() -> None:
    rng = np.random.default_rng(0)
    q1 = rng.uniform(*robot.ACTION_BOUNDS_BY_KIND["HipY"], 2000)
    q2 = rng.uniform(*robot.ACTION_BOUNDS_BY_KIND["Knee"], 2000)
    x, z = leg_fk(q1, q2)
    r1, r2 = leg_ik(x, z)
    np.testing.assert_allclose(r2, q2, atol=1e-9)
    np.testing.assert_allclose(np.angle(np.exp(1j * (r1 - q1))), 0.0, atol=1e-9)
    xr, zr = leg_fk(r1, r2)
    np.testing.assert_allclose(xr, x, atol=1e-12)
    np.testing.assert_allclose(zr, z, atol=1e-12)


def test_leg_fk_known_values() -> None:
    x, z = leg_fk(np.array(0.0), np.array(0.0))
    assert (float(x), float(z)) == pytest.approx((0.0, -(robot.UPPER_LEG + robot.LOWER_LEG)))
    # knee bent 90 deg with the thigh vertical: the shank points forward (+x)
    x, z = leg_fk(np.array(0.0), np.array(np.pi / 2))
    assert (float(x), float(z)) == pytest.approx((robot.LOWER_LEG, -robot.UPPER_LEG))


def test_leg_ik_clips_unreachable_targets() -> None:
    q1, q2 = leg_ik(np.array(0.0), np.array(-2.0))
    assert float(q2) == pytest.approx(0.0, abs=1e-9)
    assert np.isfinite(q1)


def test_period_is_0_6_s(gait: ReferenceGait) -> None:
    assert gait.period == 0.6
    np.testing.assert_allclose(gait.joint_reference(0.3), gait.joint_reference(1.3), atol=1e-12)


def test_diagonal_pairs_in_phase_and_half_a_period_apart(gait: ReferenceGait) -> None:
    np.testing.assert_array_equal(PAIR_OFFSET, [0.0, 0.5, 0.5, 0.0])
    for p in PHASES:
        q = gait.joint_reference(p)
        np.testing.assert_allclose(q[FL], q[HR], atol=1e-12)
        np.testing.assert_allclose(q[FR], q[HL], atol=1e-12)
        np.testing.assert_allclose(q[FL], gait.joint_reference(p + 0.5)[FR], atol=1e-9)
        c = gait.contact_reference(p)
        assert c[0] == c[3] and c[1] == c[2] and c[0] != c[1]
    # the pairs really move (not a standing gait)
    q = np.array([gait.joint_reference(p) for p in PHASES])
    assert np.ptp(q[:, FL], axis=0)[1:].min() > 0.05


def test_contact_reference_half_of_the_period(gait: ReferenceGait) -> None:
    c = np.array([gait.contact_reference(p) for p in PHASES])
    np.testing.assert_allclose(c.mean(axis=0), 0.5)
    # one stance and one swing per period for each foot
    changes = np.sum(c != np.roll(c, 1, axis=0), axis=0)
    np.testing.assert_array_equal(changes, [2, 2, 2, 2])


def test_swing_feet_lift_stance_feet_stay_down(gait: ReferenceGait) -> None:
    for p in PHASES:
        _, z = gait.foot_targets(p)
        stance = gait.contact_reference(p)
        np.testing.assert_allclose(z[stance], gait.z0, atol=1e-12)
        assert np.all(z[~stance] >= gait.z0 - 1e-12)
    z_max = max(gait.foot_targets(p)[1].max() for p in PHASES)
    assert z_max - gait.z0 == pytest.approx(gait.cfg.swing_height, rel=1e-3)


def test_stance_foot_moves_back_at_the_stride_speed(gait: ReferenceGait) -> None:
    """In stance the foot sweeps back at stride_gain * forward_speed (relative to the hip)."""
    dt = 1e-3
    p = 0.1  # FL in stance
    x0, _ = gait.foot_targets(p)
    x1, _ = gait.foot_targets(p + dt / gait.period)
    v = (x1 - x0) / dt
    assert v[0] == pytest.approx(-gait.cfg.stride_gain * gait.cfg.forward_speed, rel=1e-6)


def test_joint_references_within_action_bounds(gait: ReferenceGait) -> None:
    q = np.array([gait.joint_reference(p) for p in PHASES])
    assert np.all(q >= robot.ACTION_LOW) and np.all(q <= robot.ACTION_HIGH)
    assert np.all(q[:, 0::3] == 0.0), "hip roll stays at 0"
    # and inside the MJCF joint ranges (table S2)
    lo = np.deg2rad([robot.JOINT_RANGE_DEG[k][0] for _ in robot.LEGS for k in robot.JOINT_KINDS])
    hi = np.deg2rad([robot.JOINT_RANGE_DEG[k][1] for _ in robot.LEGS for k in robot.JOINT_KINDS])
    assert np.all(q >= lo) and np.all(q <= hi)


def test_joint_velocity_is_the_derivative(gait: ReferenceGait) -> None:
    p, h = 0.2, 1e-5
    fd = (gait.joint_reference(p + h) - gait.joint_reference(p - h)) / (2 * h * gait.period)
    np.testing.assert_allclose(gait.joint_velocity(p), fd, rtol=1e-3, atol=1e-6)


def test_phase_vector() -> None:
    np.testing.assert_allclose(phase_vector(0.0), [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(phase_vector(0.25), [1.0, 0.0], atol=1e-12)
    for p in PHASES:
        assert np.linalg.norm(phase_vector(p)) == pytest.approx(1.0)
