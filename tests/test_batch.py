"""The batch path (melacli.env.batch) against the per-env reference (LocomotionEnv.step).

Two VectorEnvs on the same seeds step in lockstep, one on ``path="reference"`` (every env's
own ``LocomotionEnv.step``, bitwise equal to a hand-stepped LocomotionEnv: test_vector.py) and
one on ``path="batch"``; every output of every step must agree to TOL: observations (also the
final observation before an autoreset), the reward, every table S3 term, terminations,
truncations, divergence, contacts, clocks, goals, reset poses and the episode statistics. The
episodes are short, so they cover resets (autoresets drawing fall poses and gait states), and
random actions, so robots fall (body contact, tilt) and terminate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from melacli.env.locomotion import LocomotionEnv
from melacli.env.vector import VectorEnv
from melacli.eval.scenarios import get_scenario

TOL = 1e-9
SHORT = {"episode_s": 1.2}  # 30 policy steps: several resets in 90 steps


def _actions(n_steps: int, n_envs: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (n_steps, n_envs, 12)).astype(np.float32)


def _assert_same_step(ref: tuple, got: tuple, where: str) -> dict[str, int]:
    """Every output of one VectorEnv.step equal to TOL; returns counts of what happened."""
    names = ("obs", "reward", "terminated", "truncated")
    for name, a, b in zip(names, ref[:4], got[:4]):
        np.testing.assert_allclose(b, a, rtol=0, atol=TOL, err_msg=f"{where}: {name}")
    ia, ib = ref[4], got[4]
    assert set(ia) == set(ib)
    assert set(ia["reward_terms"]) == set(ib["reward_terms"]) and ia["reward_terms"]
    for term, v in ia["reward_terms"].items():
        np.testing.assert_allclose(ib["reward_terms"][term], v, rtol=0, atol=TOL, err_msg=term)
    for key in ("final_obs", "episode_return", "time", "goal"):
        np.testing.assert_allclose(ib[key], ia[key], rtol=0, atol=TOL, err_msg=f"{where}: {key}")
    for key in ("done", "diverged", "episode_length", "foot_contacts", "body_contact"):
        np.testing.assert_array_equal(ib[key], ia[key], err_msg=f"{where}: {key}")
    assert ib["reset_pose"] == ia["reset_pose"], where
    return {
        "resets": int(ia["done"].sum()),
        "terminated": int(np.sum(ref[2])),
        "fall_resets": sum(p not in ("", "gait") for p in ia["reset_pose"]),
        "body_contact": int(ia["body_contact"].sum()),
    }


def _lockstep(
    a: VectorEnv, b: VectorEnv, actions: np.ndarray, before_step: Any = None
) -> dict[str, int]:
    """Step ``a`` (reference) and ``b`` (batch) with the same actions, comparing every step."""
    counts: dict[str, int] = {}
    for k, act in enumerate(actions):
        if before_step is not None:
            before_step(k)
        c = _assert_same_step(a.step(act), b.step(act), f"step {k}")
        for name, v in c.items():
            counts[name] = counts.get(name, 0) + v
    return counts


CONFIGS = [
    ("fall-recovery", SHORT),
    ("trotting", SHORT),
    ("target-following", SHORT),
    # the other termination and heading settings
    ("trotting", {**SHORT, "termination_contact": "trunk", "trot_heading": "current"}),
    ("target-following", {**SHORT, "terminate_on_tilt": True, "filter_enabled": False}),
    # domain randomisation (model edits, late actions, noise, pushes) and the motor envelope
    (
        "target-following",
        {
            **SHORT,
            "randomize": {"enabled": True, "push_interval_s": [0.2, 0.6]},
            "motor": {"model": "envelope"},
        },
    ),
    ("fall-recovery", {**SHORT, "motor": {"model": "envelope", "update_ms": 5}}),
    # the base velocity observed in the frame of the desired velocity
    ("trotting", {**SHORT, "lin_vel_frame": "command"}),
    ("target-following", {**SHORT, "lin_vel_frame": "command"}),
    # goals that move at a speed drawn per episode
    ("target-following", {**SHORT, "goal_motion": [0.2, 0.6], "goal_speed": 0.5}),
    # heading hold: a goal ahead, a heading error at reset and a reference that turns back
    (
        "trotting",
        {
            **SHORT,
            "trot_goal_m": 2.0,
            "trot_heading_error_deg": 30.0,
            "gait": {"heading_gain": 2.0},
        },
    ),
    # the training terrain: boxes placed at random each episode, feet and shins on their edges,
    # and a slope whose foot lies within reach
    (
        "target-following",
        {
            **SHORT,
            "terrain": {
                "enabled": True,
                "field_m": 1.5,
                "clear_m": 0.3,
                "share": 0.8,
                "ramp_share": 0.3,
                "slope_share": 0.5,
                "slope_start_m": [0.5, 0.8],
            },
            # feet against the boxes' faces and edges: the stumble term (30 deg: more of them),
            # and feet sliding over the edges: the slip term
            "reward": {"foot_stumble": 0.05, "foot_slip": 0.05},
            "stumble_deg": 30.0,
        },
    ),
    # target following's reference turning towards its (moving) goal, observed at most 1 m away
    (
        "target-following",
        {
            **SHORT,
            "goal_motion": [0.2, 0.6],
            "gait": {"heading_gain": 2.0},
            "goal_obs_max_m": 1.0,
        },
    ),
    # the yaw-velocity term tracking a yaw rate towards near goals, the reference on the spot
    (
        "target-following",
        {
            **SHORT,
            "yaw_rate_gain": 2.0,
            "yaw_rate_alpha": -1.0,
            "goal_near_share": 0.5,
            "goal_near_stand": 0.5,
            "goal_near_switch": 1.0,
            "goal_near_switch_s": [0.2, 1.0],
            "goal_position_radius": 0.3,
            "reward": {"yaw_velocity": 0.1, "goal_hold": 0.1},
            "gait": {"spin_rate": 1.0},
        },
    ),
]


@pytest.mark.parametrize(("task", "config"), CONFIGS)
def test_batch_path_equals_reference_on_recorded_episodes(task: str, config: dict) -> None:
    acts = _actions(90, 6)
    with (
        VectorEnv(task, 6, config, seed=4, path="reference") as a,
        VectorEnv(task, 6, config, n_threads=2, seed=4, path="batch") as b,
    ):
        oa, ia = a.reset()
        ob, ib = b.reset()
        np.testing.assert_array_equal(ob, oa)
        assert ib["pose"] == ia["pose"]
        counts = _lockstep(a, b, acts)
        # the episodes covered what they should
        assert counts["resets"] >= 6
        if task != "trotting":
            assert counts["fall_resets"] >= 2  # fall poses drawn at autoreset
        if task == "trotting":
            assert counts["terminated"] >= 2  # falls end trotting episodes
        assert counts["body_contact"] >= 1


@pytest.mark.parametrize(
    ("scenario", "overrides"),
    [
        ("box-impact", {"at_s": 0.4}),
        ("motor-failure-front", {"at_s": 0.4, "duration_s": 0.8}),
        ("steering-on-spot", {"switch_s": 0.8}),  # the hook moves the goal
        ("fall-poses", {}),
    ],
)
def test_batch_path_equals_reference_under_scenario_disturbances(
    scenario: str, overrides: dict
) -> None:
    """Scenario models (a box, a motor failure that changes the model's gains, a moving goal,
    fall poses) with the scenario's hook run before every step, as ``mela eval`` does."""
    sc = get_scenario(scenario)
    p = sc.params([f"{k}={v}" for k, v in overrides.items()])
    n = 3

    def envs() -> list[LocomotionEnv]:
        # one model per env: the motor failure edits its env's model
        return [
            LocomotionEnv(
                sc.task, sc.env_config(p), model=sc.build_model(p, np.random.default_rng(i))
            )
            for i in range(n)
        ]

    a = VectorEnv.from_envs(envs(), seed=8, path="reference")
    b = VectorEnv.from_envs(envs(), n_threads=2, seed=8, path="batch")
    states: dict[int, list[dict]] = {id(a): [{} for _ in range(n)], id(b): [{} for _ in range(n)]}
    with a, b:
        for v in (a, b):
            v.reset(seed=30, options=sc.reset_options(p, 0))
            for env, st in zip(v.envs, states[id(v)]):
                sc.begin(env, p, st)

        def hook(_: int) -> None:
            for v in (a, b):
                for env, st in zip(v.envs, states[id(v)]):
                    sc.hook(env, env.t, p, st)

        steps = int(round(min(p.episode_s, 2.0) / a.envs[0].period))
        _lockstep(a, b, _actions(steps, n, seed=2) * 0.3, before_step=hook)
        if scenario == "box-impact":
            assert all(st.get("launched") for st in states[id(b)])


def test_diverged_rows_match_the_reference() -> None:
    """A row whose state blows up: zero observation and reward, terminated, then reset."""
    acts = _actions(6, 3)
    with (
        VectorEnv("trotting", 3, seed=2, path="reference") as a,
        VectorEnv("trotting", 3, seed=2, path="batch") as b,
    ):
        a.reset()
        b.reset()
        _lockstep(a, b, acts[:2])
        for v in (a, b):
            v.envs[1].physics.data.qvel[:] = 1e5
        ra, rb = a.step(acts[2]), b.step(acts[2])
        assert ra[4]["diverged"][1] and not ra[4]["diverged"][[0, 2]].any()
        _assert_same_step(ra, rb, "diverged step")
        assert (rb[4]["final_obs"][1] == 0).all() and rb[1][1] == 0.0
        _lockstep(a, b, acts[3:])


def test_batch_snapshots_resume_exactly_and_cross_paths() -> None:
    """A batch run restored from its snapshot continues bitwise as the uninterrupted run; a
    reference snapshot continues on the batch path within TOL (one snapshot layout)."""
    acts = _actions(60, 4, seed=3)
    with VectorEnv("target-following", 4, SHORT, seed=5) as full:
        full.reset()
        for act in acts[:25]:
            full.step(act)
        snap = full.get_state()
        rest = [full.step(act) for act in acts[25:]]
    with VectorEnv("target-following", 4, SHORT, seed=99) as resumed:
        np.testing.assert_array_equal(resumed.set_state(snap), snap["obs"])
        for k, act in enumerate(acts[25:]):
            got = resumed.step(act)
            for u, v in zip(got[:4], rest[k][:4]):
                np.testing.assert_array_equal(u, v)
            for term, v in rest[k][4]["reward_terms"].items():
                np.testing.assert_array_equal(got[4]["reward_terms"][term], v)
    with (
        VectorEnv("target-following", 4, SHORT, seed=5, path="reference") as a,
        VectorEnv("target-following", 4, SHORT, seed=77, path="batch") as b,
    ):
        a.reset()
        for act in acts[:25]:
            a.step(act)
        b.set_state(a.get_state())
        _lockstep(a, b, acts[25:])


def test_batch_rewards_match_reference_terms_on_one_state() -> None:
    """The batched terms of a single robot equal melacli.env.rewards' on the same inputs (a
    mid-episode state of target following, every term weighted)."""
    env = LocomotionEnv("target-following")
    env.reset(seed=3)
    for a in _actions(12, 1, seed=9)[:, 0]:
        env.step(a * 0.2)
    feet, body, _ = env.physics.contacts_with_trunk()
    from melacli.env import rewards as R

    _, ref_terms = R.compute(env._reward_inputs(feet, body), env.weights)
    with VectorEnv.from_envs([env], path="batch") as venv:
        batch = venv._batch
        assert batch is not None
        batch.sync([0])
        # re-read the current state without stepping: physics with zero substeps
        batch.nstep = 0
        batch.physics(range(1), np.zeros((1, 12)) + env.physics.data.ctrl[env._act_index])
        batch._t -= env.period  # finish() advances the clock by one period
        batch._steps -= 1
        res = batch.finish()
    assert set(res.terms) == set(ref_terms) and len(ref_terms) == 14
    for term, v in ref_terms.items():
        assert abs(res.terms[term][0] - v) <= TOL, term
