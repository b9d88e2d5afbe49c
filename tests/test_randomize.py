"""Domain randomisation (``env.randomize``): reproducible draws inside their ranges, applied to
the model, late actions, observation noise, pushes on the policy grid, exact save/restore, and
the per-episode log of a training run."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from helpers_train import train_tiny

from melacli.env import layout
from melacli.env.config import EnvConfig
from melacli.env.locomotion import LocomotionEnv
from melacli.env.randomize import DRAW_NAMES, OBS_NOISE_STD
from melacli.eval.scenarios.robustness import robot_mass

ON = {"enabled": True}
NO_PUSH = {"push_force_n": [0.0, 0.0]}


def _env(task: str = "trotting", **rz: object) -> LocomotionEnv:
    return LocomotionEnv(task, {"randomize": {**ON, **rz}, "terminate_on_body_contact": False})


def test_off_by_default_and_bad_ranges_name_the_field() -> None:
    assert LocomotionEnv("trotting").randomizer is None
    with pytest.raises(ValueError, match="mass_scale"):
        EnvConfig.model_validate({"randomize": {"mass_scale": [1.3, 0.7]}})


def test_draws_are_reproducible_inside_their_ranges_and_applied_to_the_model() -> None:
    cfg = EnvConfig().randomize
    a, b, c = _env(), _env(), _env()
    seen = []
    for seed in range(6):
        _, ia = a.reset(seed=seed)
        _, ib = b.reset(seed=seed)
        _, ic = c.reset(seed=seed + 100)
        np.testing.assert_array_equal(ia["randomization"], ib["randomization"])
        assert not np.array_equal(ia["randomization"], ic["randomization"])
        d = dict(zip(DRAW_NAMES, ia["randomization"]))
        seen.append(d["latency"])
        assert cfg.floor_friction[0] <= d["floor_friction"] <= cfg.floor_friction[1]
        assert cfg.mass_scale[0] <= d["mass_scale"] <= cfg.mass_scale[1]
        assert math.hypot(d["com_dx_m"], d["com_dy_m"]) <= cfg.com_shift_m[1] + 1e-12
        m = a.model
        floor = a.randomizer.floor
        assert m.geom_friction[floor, 0] == pytest.approx(d["floor_friction"])
        assert robot_mass(m) == pytest.approx(40.0 * d["mass_scale"], rel=1e-6)
        gains = m.actuator_gainprm[a.physics.idx.actuators, 0]
        assert gains.mean() == pytest.approx(700.0 * d["kp_scale_mean"])
        np.testing.assert_allclose(m.actuator_biasprm[a.physics.idx.actuators, 1], -gains)
        lim = m.actuator_forcerange[a.physics.idx.actuators, 1] / a.motor.peak
        assert lim.mean() == pytest.approx(d["motor_strength_mean"])
    assert 0.0 < np.mean(seen) < 1.0  # latency_prob 0.5: some episodes late, some not


def test_the_same_seed_gives_the_same_episode() -> None:
    rng = np.random.default_rng(0)
    acts = rng.uniform(-0.3, 0.3, (60, 12))
    runs = []
    for _ in range(2):
        env = _env("target-following", push_interval_s=[0.3, 0.6])
        obs, _ = env.reset(seed=7)
        out = [obs]
        for a in acts:
            out.append(env.step(a)[0])
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_latency_applies_each_action_one_policy_step_late() -> None:
    env = LocomotionEnv(
        "trotting",
        {"randomize": {**ON, "latency_prob": 1.0, **NO_PUSH}, "filter_enabled": False},
    )
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (5, 12))
    refs = [env.step(a)[4]["reference"] for a in acts]
    amap = env.action_map
    np.testing.assert_allclose(refs[0], amap.to_reference(acts[0]))  # nothing earlier
    for k in range(1, 5):
        np.testing.assert_allclose(refs[k], amap.to_reference(acts[k - 1]))


def test_observation_noise_has_the_configured_spread_per_field() -> None:
    """Same physics (no pushes, no latency, fixed actions) with and without noise: the
    difference of the observations is the noise."""
    rz = {**NO_PUSH, "latency_prob": 0.0}
    noisy = LocomotionEnv("target-following", {"randomize": {**ON, **rz, "obs_noise": 2.0}})
    clean = LocomotionEnv("target-following", {"randomize": {**ON, **rz, "obs_noise": 0.0}})
    noisy.reset(seed=3)
    clean.reset(seed=3)
    stance = noisy.action_map.to_action(noisy.gait.joint_reference(0.0))
    diffs = []
    for _ in range(200):
        diffs.append(noisy.step(stance)[0] - clean.step(stance)[0])
    d = np.array(diffs, dtype=np.float64)
    F = layout.FIELDS
    for field, std in OBS_NOISE_STD.items():
        got = d[:, F[field]].std()
        assert got == pytest.approx(2.0 * std, rel=0.25), field
    assert np.all(d[:, F["phase"]] == 0.0)


def test_pushes_act_on_the_policy_grid_with_the_drawn_force() -> None:
    env = _env(
        push_force_n=[300.0, 300.0], push_duration_s=[0.08, 0.08], push_interval_s=[0.4, 0.4]
    )
    env.reset(seed=0)
    trunk = env.physics.idx.trunk
    stance = env.action_map.to_action(env.gait.joint_reference(0.0))
    on = []
    for _ in range(30):
        rz = env.randomizer
        rz.push(env.physics.data, env.t)  # what step() does first: idempotent
        f = env.physics.data.xfrc_applied[trunk, :3].copy()
        on.append(np.linalg.norm(f))
        env.step(stance)
    on = np.array(on)
    # pushes of 2 policy steps (0.08 s): the first 0.4 s in (step 10), the next 0.4 s after
    # the first ended (0.48 + 0.4 s: step 22)
    assert list(np.flatnonzero(on > 0)) == [10, 11, 22, 23]
    np.testing.assert_allclose(on[on > 0], 300.0)


def test_state_restore_continues_exactly_under_randomisation() -> None:
    rng = np.random.default_rng(2)
    acts = rng.uniform(-0.3, 0.3, (40, 12))
    a = _env("target-following", push_interval_s=[0.2, 0.4], latency_prob=1.0)
    a.reset(seed=5)
    for act in acts[:20]:
        a.step(act)
    snap = a.get_state()
    ref = [a.step(act)[0] for act in acts[20:]]
    b = _env("target-following", push_interval_s=[0.2, 0.4], latency_prob=1.0)
    b.reset(seed=99)  # another episode: other draws, then the snapshot's
    b.set_state(snap)
    got = [b.step(act)[0] for act in acts[20:]]
    np.testing.assert_array_equal(np.array(got), np.array(ref))


def test_training_logs_every_episode_draw(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train_tiny("trotting", run, "env.randomize.enabled=true", "train.total_samples=200")
    with open(run / "randomization.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and list(rows[0]) == ["samples", "env", *DRAW_NAMES]
    assert {r["env"] for r in rows if r["samples"] == "0"} == {"0", "1"}  # the first resets
    assert len(rows) > 2  # 1 s episodes: autoresets within 200 samples


def test_paper_presets_leave_randomisation_off_and_the_robust_preset_turns_it_on() -> None:
    from melacli.train.runconfig import load_run_config

    for stage, preset in [("cotrain", "paper"), ("cotrain", "quick"), ("trotting", "paper")]:
        cfg = load_run_config(stage, preset)
        assert not cfg.env.randomize.enabled and cfg.env.motor.model == "peak", preset
    robust = load_run_config("cotrain", "robust")
    assert robust.env.randomize.enabled and robust.env.motor.model == "envelope"
    assert robust.init == "mela"  # a continuation of the shipped MELA policy
