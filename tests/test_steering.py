"""The steering functions both env paths share: hand-computed values, and the same numbers for
one env (floats) as for a batch (arrays)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from melacli.env import steering as S
from melacli.env.config import GaitConfig


def test_wrap_and_bearing_by_hand() -> None:
    assert S.wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert S.wrap(-0.25) == pytest.approx(-0.25)
    # goal straight left of a robot facing +x: yaw 0 minus bearing pi/2; 2 m away
    err, d2 = S.bearing_error(0.0, np.array([1.0, 1.0]), np.array([1.0, 3.0]))
    assert (err, d2) == (pytest.approx(-math.pi / 2), pytest.approx(4.0))
    # facing -x (yaw pi), goal behind-right at bearing -pi/2 + 0: error pi - (-pi/2) wraps
    err, _ = S.bearing_error(math.pi, np.zeros(2), np.array([0.0, -1.0]))
    assert err == pytest.approx(-math.pi / 2)


def test_turn_and_yaw_rate_clip_and_vanish_on_the_goal() -> None:
    assert S.heading_turn(0.2, 2.0, 1.0) == pytest.approx(-0.4)
    assert S.heading_turn(-2.0, 2.0, 1.0) == pytest.approx(1.0)
    assert S.yaw_rate_target(-0.3, 1.0, 2.0, 1.5) == pytest.approx(0.6)
    assert S.yaw_rate_target(-3.0, 1.0, 2.0, 1.5) == pytest.approx(1.5)
    assert S.yaw_rate_target(-3.0, (0.5 * S.SPIN_MIN_DIST_M) ** 2, 2.0, 1.5) == 0.0


def test_spin_steer_on_the_spot_near_the_goal_full_stride_beyond() -> None:
    g = GaitConfig(spin_rate=1.2, spin_deg=30.0, spin_turn=0.5)
    # 0.2 m away (within goal_reached 0.3), goal 15 deg to the left: f = 0.5
    stride, turn, spin = S.spin_steer(-math.radians(15), 0.04, 0.3, g, 0.7)
    assert (stride, turn, spin) == (0.0, pytest.approx(0.25), pytest.approx(0.6))
    # 1 m away: the full stride with the given heading turn, no spin
    assert S.spin_steer(-math.radians(15), 1.0, 0.3, g, 0.7) == (1.0, 0.7, 0.0)
    # on the goal: on the spot, no turn
    assert S.spin_steer(1.0, 1e-4, 0.3, g, 0.7) == (0.0, 0.0, 0.0)


def test_spin_stride_is_the_near_goal_references_forward_stride() -> None:
    """spin_stride replaces only the near-goal stride (0 by default); farther it stays 1."""
    g = GaitConfig(spin_rate=1.2, spin_deg=30.0, spin_turn=0.5, spin_stride=0.14)
    stride, turn, spin = S.spin_steer(-math.radians(15), 0.04, 0.3, g, 0.7)
    assert (stride, turn, spin) == (pytest.approx(0.14), pytest.approx(0.25), pytest.approx(0.6))
    assert S.spin_steer(-math.radians(15), 1.0, 0.3, g, 0.7) == (1.0, 0.7, 0.0)
    assert float(S.spin_steer(1.0, 1e-4, 0.3, g, 0.7)[0]) == pytest.approx(0.14)


def test_floats_and_arrays_give_the_same_numbers() -> None:
    rng = np.random.default_rng(0)
    yaw = rng.uniform(-4, 4, 50)
    base, goal = rng.uniform(-1, 1, (50, 2)), rng.uniform(-1, 1, (50, 2))
    g = GaitConfig(spin_rate=1.0)
    err, d2 = S.bearing_error(yaw, base, goal)
    steer = S.spin_steer(err, d2, 0.5, g, S.heading_turn(err, 2.0, 1.0))
    rate = S.yaw_rate_target(err, d2, 2.0, 1.5)
    for i in range(50):
        e, q = S.bearing_error(float(yaw[i]), base[i], goal[i])
        assert (e, q) == (err[i], d2[i])
        one = S.spin_steer(e, q, 0.5, g, S.heading_turn(e, 2.0, 1.0))
        assert [float(x) for x in one] == [float(x[i]) for x in steer]
        assert float(S.yaw_rate_target(e, q, 2.0, 1.5)) == rate[i]


def test_cap_goal_keeps_the_direction_and_shortens_only_far_goals() -> None:
    assert S.cap_goal(3.0, 4.0, 2.5) == (pytest.approx(1.5), pytest.approx(2.0))
    assert S.cap_goal(0.3, -0.4, 2.5) == (pytest.approx(0.3), pytest.approx(-0.4))
    assert S.cap_goal(3.0, 4.0, 0.0) == (3.0, 4.0)  # 0: as it is
    gx, gy = S.cap_goal(np.array([3.0, 0.0, 0.0]), np.array([4.0, 0.5, 0.0]), 2.5)
    np.testing.assert_allclose(gx, [1.5, 0.0, 0.0])
    np.testing.assert_allclose(gy, [2.0, 0.5, 0.0])  # a goal on the base stays there
