"""The reward terms of table S3 against hand-computed values; the weights of table S4."""

from __future__ import annotations

import math

import numpy as np
import pytest

from melacli.env import rewards as R
from melacli.env.config import RewardWeights
from melacli.env.tasks import TABLE_S4, TASKS, default_env_config


def inputs(**changes) -> R.RewardInputs:
    """A standing robot at the target height, everything at its desired value, then ``changes``."""
    base = dict(
        gravity_body=np.array([0.0, 0.0, -1.0]),
        base_height=0.48,
        base_vel=np.zeros(3),
        base_vel_target=np.zeros(3),
        joint_torque=np.zeros(12),
        joint_vel=np.zeros(12),
        joint_pos=np.zeros(12),
        foot_contacts=np.ones(4, dtype=bool),
        body_contact=False,
        yaw_rate=0.0,
        foot_height=np.zeros(4),
        foot_vel=np.zeros((4, 2)),
        base_xy=np.zeros(2),
        foot_xy=np.array([[0.33, 0.2], [0.33, -0.2], [-0.33, 0.2], [-0.33, -0.2]]),
        target_height=0.48,
        swing_height=0.08,
        joint_pos_ref=np.zeros(12),
        contact_ref=np.ones(4, dtype=bool),
        goal_dir_body=np.array([1.0, 0.0, 0.0]),
        goal_xy=np.zeros(2),
    )
    base.update(changes)
    return R.RewardInputs(**base)


def test_alphas_of_table_s3() -> None:
    assert R.ALPHA == {
        "base_pose": -2.35,
        "base_height": -51.16,
        "base_velocity": -18.42,
        "joint_torque": -0.003,
        "joint_velocity": -0.026,
        "yaw_velocity": -7.47,
        "joint_reference": -29.88,
        "heading": -2.35,
        "goal_position": -0.74,
        "foot_clearance": -460.50,
        "foot_placement": -18.42,
    }


def test_phi() -> None:
    assert R.phi(0.38, 0.48, -51.16) == pytest.approx(math.exp(-51.16 * 0.01), rel=1e-12)
    assert R.phi([1.0, 2.0], [1.0, 2.0], -3.0) == 1.0
    assert R.phi([0.0, 0.0], [3.0, 4.0], -0.1) == pytest.approx(math.exp(-2.5), rel=1e-12)


def test_terms_are_the_weight_names() -> None:
    assert list(R.TERMS) == list(RewardWeights.model_fields)


def test_every_term_is_1_at_its_desired_value() -> None:
    # swing and stance: the feet stand still, foot placement: the feet average to the base
    s = inputs()
    for name, term in R.TERMS.items():
        assert term(s) == pytest.approx(1.0, abs=1e-12), name


E = math.exp
HAND: list[tuple[str, dict, float]] = [
    ("base_pose", {"gravity_body": np.array([0.6, 0.0, -0.8])}, E(-2.35 * (0.36 + 0.04))),
    ("base_height", {"base_height": 0.38}, E(-51.16 * 0.01)),
    ("base_height", {"base_height": 0.58, "target_height": 0.48}, E(-51.16 * 0.01)),
    (
        "base_velocity",
        {"base_vel": np.array([0.1, 0.0, 0.0]), "base_vel_target": np.array([0.3, 0.0, 0.0])},
        E(-18.42 * 0.04),
    ),
    ("joint_torque", {"joint_torque": np.full(12, 10.0)}, E(-0.003 * 1200.0)),
    ("joint_velocity", {"joint_vel": np.ones(12)}, E(-0.026 * 12.0)),
    ("foot_contact", {"foot_contacts": np.array([True, True, False, False])}, 0.5),
    ("foot_contact", {"foot_contacts": np.array([True, True, True, False])}, 0.75),
    ("foot_contact", {"foot_contacts": np.zeros(4, dtype=bool)}, 0.0),
    ("body_contact", {"body_contact": True}, 0.0),
    ("yaw_velocity", {"yaw_rate": 0.5}, E(-7.47 * 0.25)),
    # env.yaw_rate_alpha: 0.8 rad/s short of a 1.5 rad/s target at width -1
    ("yaw_velocity", {"yaw_rate": 0.7, "yaw_rate_target": 1.5, "yaw_rate_alpha": -1.0}, E(-0.64)),
    (
        # (h - h_hat) v per foot: FR (-0.08)(0.1, 0), HR (-0.08)(0, 0.2); mean (-0.002, -0.004)
        "foot_clearance",
        {
            "foot_height": np.array([0.08, 0.0, 0.08, 0.0]),
            "foot_vel": np.array([[1.0, 0.0], [0.1, 0.0], [0.0, 0.0], [0.0, 0.2]]),
        },
        E(-460.5 * (0.002**2 + 0.004**2)),
    ),
    (
        "joint_reference",
        {"joint_pos": np.array([0.1, 0.1, 0.1] + [0.0] * 9)},
        E(-29.88 * 0.03),
    ),
    ("joint_reference", {"joint_pos_ref": None}, 0.0),
    (
        "contact_reference",
        {
            "foot_contacts": np.array([True, True, False, False]),
            "contact_ref": np.array([True, False, False, True]),
        },
        0.5,
    ),
    ("contact_reference", {"contact_ref": None}, 0.0),
    ("foot_placement", {"base_xy": np.array([-0.1, 0.0])}, E(-18.42 * 0.01)),
    ("heading", {"goal_dir_body": np.array([0.0, 1.0, 0.0])}, E(-2.35 * 2.0)),
    ("heading", {"goal_dir_body": np.array([-1.0, 0.0, 0.0])}, E(-2.35 * 4.0)),
    ("heading", {"goal_dir_body": None}, 0.0),
    ("goal_position", {"goal_xy": np.array([3.0, 4.0])}, E(-0.74 * 25.0)),
    ("goal_position", {"goal_xy": None}, 0.0),
    # env.goal_position_radius: 5 m away, 1 m of it inside the radius; nearer than it: 1
    (
        "goal_position",
        {"goal_xy": np.array([3.0, 4.0]), "goal_position_radius": 1.0},
        E(-0.74 * 16.0),
    ),
    ("goal_position", {"goal_xy": np.array([0.1, 0.2]), "goal_position_radius": 0.3}, 1.0),
    ("foot_stumble", {"foot_stumbles": np.array([False, True, False, False])}, 0.75),
    ("foot_stumble", {"foot_stumbles": np.ones(4, dtype=bool)}, 0.0),
    ("foot_stumble", {"foot_stumbles": None}, 1.0),  # not computed: no stumble
    (
        # the feet on the ground slide (0.1, 0) and (0, 0.2) m/s; the swinging ones do not count
        "foot_slip",
        {
            "foot_contacts": np.array([True, True, False, False]),
            "foot_vel": np.array([[0.1, 0.0], [0.0, 0.2], [1.0, 0.0], [0.0, -2.0]]),
        },
        E(-18.42 * 0.05),
    ),
    (
        "foot_slip",
        {"foot_contacts": np.zeros(4, dtype=bool), "foot_vel": np.ones((4, 2))},
        1.0,
    ),
    # goal_hold: 0.1 m and 0.2 m from the anchor; not held (never near, or released): 1
    ("goal_hold", {"goal_hold_error": np.array([0.1, -0.2])}, E(-18.42 * 0.05)),
    ("goal_hold", {"goal_hold_error": np.array([np.nan, np.nan])}, 1.0),
    ("goal_hold", {"goal_hold_error": None}, 1.0),
]


@pytest.mark.parametrize(("name", "changes", "expected"), HAND, ids=[h[0] for h in HAND])
def test_term_against_hand_value(name: str, changes: dict, expected: float) -> None:
    assert R.TERMS[name](inputs(**changes)) == pytest.approx(expected, rel=1e-9, abs=1e-15)


def test_every_term_is_tested_by_hand() -> None:
    assert {h[0] for h in HAND} == set(R.TERMS)


def test_weighted_total_is_the_sum_of_weighted_terms() -> None:
    rng = np.random.default_rng(0)
    s = inputs(
        gravity_body=np.array([0.3, -0.2, -0.93]),
        base_height=0.41,
        base_vel=rng.normal(0, 0.2, 3),
        base_vel_target=np.array([0.3, 0.0, 0.0]),
        joint_torque=rng.normal(0, 20, 12),
        joint_vel=rng.normal(0, 2, 12),
        joint_pos=rng.normal(0, 0.2, 12),
        foot_contacts=np.array([True, False, True, False]),
        yaw_rate=0.3,
        foot_height=np.array([0.0, 0.05, 0.0, 0.07]),
        foot_vel=rng.normal(0, 0.3, (4, 2)),
        goal_dir_body=np.array([0.6, 0.8, 0.0]),
        goal_xy=np.array([2.0, 1.0]),
    )
    for task, weights in TABLE_S4.items():
        total, terms = R.compute(s, weights)
        assert set(terms) == {k for k, w in weights.items() if w != 0.0}, task
        expected = sum(w * R.TERMS[k](s) for k, w in weights.items())
        assert total == pytest.approx(expected, rel=1e-12), task
        assert total == pytest.approx(sum(weights[k] * v for k, v in terms.items()), rel=1e-12)
        assert 0.0 <= total <= sum(weights.values())


@pytest.mark.parametrize("task", list(TASKS))
def test_table_s4_weights_sum_to_1(task: str) -> None:
    weights = TABLE_S4[task]
    assert sum(weights.values()) == pytest.approx(1.0, abs=0.002)
    assert all(w > 0 for w in weights.values())
    assert set(weights) <= set(R.TERMS)
    # the task's default config carries exactly these weights
    cfg = default_env_config(task).reward.model_dump()
    assert {k: v for k, v in cfg.items() if v} == weights


def test_table_s4_subsets() -> None:
    # fall recovery uses terms (i)-(vii), trotting (i)-(xii), target following all 14 of
    # table S3 (foot_stumble, foot_slip and goal_hold, ours, come after them and are in no
    # table S4 task)
    names = list(R.TERMS)[:14]
    assert list(R.TERMS)[14:] == ["foot_stumble", "foot_slip", "goal_hold"]
    assert list(TABLE_S4["fall-recovery"]) == names[:7]
    assert list(TABLE_S4["trotting"]) == names[:12]
    assert list(TABLE_S4["target-following"]) == names
