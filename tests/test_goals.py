"""Goal drawing (melacli.env.goals): distances, bearings and speeds within their config
ranges, one seed one goal, and trotting's goal ahead by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from melacli.env import goals
from melacli.env.config import EnvConfig

BASE = np.array([1.0, -2.0])


def _cfg(**kw: object) -> EnvConfig:
    return EnvConfig.model_validate(kw)


def test_goals_lie_within_the_radius_and_cover_the_disc() -> None:
    cfg = _cfg(goal_radius=6.0)
    rng = np.random.default_rng(0)
    r = np.array([np.hypot(*(goals.draw_goal(cfg, None, BASE, rng) - BASE)) for _ in range(4000)])
    assert r.max() <= 6.0
    # uniform over the disc: half the goals within 6 / sqrt(2) m
    assert np.mean(r <= 6.0 / math.sqrt(2)) == pytest.approx(0.5, abs=0.03)


def test_near_goals_take_their_share_and_distance() -> None:
    cfg = _cfg(goal_near_share=0.25, goal_near_m=(0.15, 0.3), goal_radius=6.0)
    rng = np.random.default_rng(1)
    r = np.array([np.hypot(*(goals.draw_goal(cfg, None, BASE, rng) - BASE)) for _ in range(4000)])
    near = r <= 0.3
    # the near share plus the disc's own goals within 0.3 m ((0.3 / 6)^2 of the rest)
    assert np.mean(near) == pytest.approx(0.25 + 0.75 * 0.0025, abs=0.02)
    assert np.mean(r[near] >= 0.15) > 0.99


def test_one_seed_gives_one_goal() -> None:
    cfg = _cfg(goal_near_share=0.3)
    a = [goals.draw_goal(cfg, None, BASE, np.random.default_rng(7)) for _ in range(2)]
    np.testing.assert_array_equal(a[0], a[1])


def test_goal_velocity_speed_in_range() -> None:
    cfg = _cfg(goal_motion=(0.2, 0.4))
    rng = np.random.default_rng(2)
    v = np.array([goals.draw_goal_velocity(cfg, rng) for _ in range(500)])
    s = np.hypot(v[:, 0], v[:, 1])
    assert s.min() >= 0.2 - 1e-12 and s.max() <= 0.4 + 1e-12


def test_ahead_by_hand() -> None:
    np.testing.assert_allclose(goals.ahead(BASE, math.pi / 2, 2.0), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(goals.ahead(np.array([0.0, 0.0, 0.5]), 0.0, 1.5), [1.5, 0.0])


def test_goal_hold_anchors_within_reach_and_releases_only_far_beyond_it() -> None:
    """A trunk walking along x towards a goal at (1, 0), reach 0.3 m: not held at 0.5 m; held
    at 0.25 m with that offset (the error then is the walk since); still held 0.55 m off (walking
    away does not free it), released past 0.6 m; a batch row each the same."""
    goal = np.array([1.0, 0.0])
    off = np.full(2, np.nan)
    goals.update_hold(off, np.array([0.5, 0.0]), goal, 0.3)
    assert np.isnan(off).all()
    goals.update_hold(off, np.array([0.75, 0.0]), goal, 0.3)
    np.testing.assert_allclose(off, [-0.25, 0.0])
    goals.update_hold(off, np.array([0.9, 0.1]), goal, 0.3)  # nearer: the anchor stays
    np.testing.assert_allclose(off, [-0.25, 0.0])
    np.testing.assert_allclose(goals.hold_error(off, np.array([0.9, 0.1]), goal), [0.15, 0.1])
    goals.update_hold(off, np.array([0.45, 0.0]), goal, 0.3)  # 0.55 m: within 0.3 + 0.3
    np.testing.assert_allclose(off, [-0.25, 0.0])
    goals.update_hold(off, np.array([0.35, 0.0]), goal, 0.3)  # 0.65 m: released
    assert np.isnan(off).all()
    batch = np.full((3, 2), np.nan)
    batch[2] = [-0.25, 0.0]
    base = np.array([[0.5, 0.0], [0.8, 0.0], [0.35, 0.0]])
    goals.update_hold(batch, base, np.tile(goal, (3, 1)), 0.3)
    assert np.isnan(batch[0]).all() and np.isnan(batch[2]).all()
    np.testing.assert_allclose(batch[1], [-0.2, 0.0])
