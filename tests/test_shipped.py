"""The policies mela ships: present, matching their records, loadable by name, and they act."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from melacli import policies
from melacli.checkpoint import load_policy
from melacli.env.locomotion import LocomotionEnv
from melacli.errors import MelaError
from melacli.eval.policies import load_any_policy

STAGE1 = ("fall-recovery", "trotting")


def test_both_stage1_experts_ship() -> None:
    assert set(STAGE1) <= set(policies.available())


@pytest.mark.parametrize("name", STAGE1)
def test_shipped_file_matches_its_record(name: str) -> None:
    rec = policies.record(name)
    path = policies.shipped_path(name)
    assert rec["sha256"] == policies.file_sha256(path)
    assert rec["command"].startswith("mela pretrain " + name)
    assert len(rec["commit"]) >= 7
    assert path.stat().st_size < 1_000_000  # a few hundred kB


@pytest.mark.parametrize("name", STAGE1)
def test_shipped_policy_loads_by_name_and_describes_itself(name: str) -> None:
    actor, blob = load_policy(name)
    meta = blob["meta"]
    assert meta["stage"] == name and meta["task"] == name
    assert meta["action"]["kind"] == "joint-range"
    assert blob["config"]["env"]["action"]["mapping"] == "joint-range"
    assert load_any_policy(name).action_map.mapping == "joint-range"


@pytest.mark.parametrize(("name", "pose"), [("trotting", "gait"), ("fall-recovery", "stand")])
def test_shipped_policy_stays_upright_in_a_short_rollout(name: str, pose: str) -> None:
    pol = load_any_policy(name)
    env = LocomotionEnv(name, {"episode_s": 3.0})
    env.mask = np.ones_like(env.mask)
    env.set_action_map(pol.action_map)
    env.set_trot_goal(pol.trot_goal_m)  # as mela eval does: the goal ahead it was trained with
    obs, _ = env.reset(seed=7, options={"pose": pose, "yaw": 0.0})
    x0 = env.physics.base_pos()[0]
    for _ in range(env.max_steps):
        a, _ = pol.act(obs, env)
        obs, _, term, trunc, _ = env.step(a)
        assert not term
        if trunc:
            break
    assert env.physics.tilt() < np.radians(30) and env.physics.base_height() > 0.38
    if name == "trotting":
        assert env.physics.base_pos()[0] - x0 > 0.3  # 3 s at >= 0.1 m/s forward (yaw 0)


def test_a_tampered_shipped_file_is_refused(tmp_path: Path, monkeypatch) -> None:
    for f in ("trotting.pt", "trotting.json"):
        shutil.copy(policies.POLICY_DIR / f, tmp_path / f)
    data = bytearray((tmp_path / "trotting.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "trotting.pt").write_bytes(bytes(data))
    monkeypatch.setattr(policies, "POLICY_DIR", tmp_path)
    with pytest.raises(MelaError, match="does not match its record"):
        policies.shipped_path("trotting")


def test_amend_sets_the_goal_cap_and_keeps_the_training_record(tmp_path: Path, monkeypatch) -> None:
    """``ship amend``: the file's observation record gets ``goal_obs_max_m`` (the evaluation
    adopts it), the record its new sha256 and a deployment entry; the weights, the training
    command and commit stay."""
    from melacli.policies import ship

    for f in ("trotting.pt", "trotting.json"):
        shutil.copy(policies.POLICY_DIR / f, tmp_path / f)
    monkeypatch.setattr(policies, "POLICY_DIR", tmp_path)
    monkeypatch.setattr(ship, "POLICY_DIR", tmp_path)
    before = policies.record("trotting")
    old_state = load_policy(tmp_path / "trotting.pt")[1]["state_dict"]
    ship.amend("trotting", 1.5, "abc1234", "far goals")
    rec = policies.record("trotting")
    assert rec["sha256"] == policies.file_sha256(policies.shipped_path("trotting"))
    assert (rec["command"], rec["commit"]) == (before["command"], before["commit"])
    assert rec["deployment"][-1]["observation"] == {"goal_obs_max_m": 1.5}
    assert load_any_policy(tmp_path / "trotting.pt").goal_obs_max_m == 1.5
    new_state = load_policy(tmp_path / "trotting.pt")[1]["state_dict"]
    assert all(torch.equal(old_state[k], new_state[k]) for k in old_state)


def test_unknown_shipped_name_lists_the_choices() -> None:
    with pytest.raises(MelaError, match="choose one of fall-recovery, trotting"):
        policies.shipped_path("galloping")


STAGE2 = tuple(n for n in ("mela", "moe") if n in policies.available())


@pytest.mark.parametrize("name", STAGE2)
def test_shipped_gated_policy_matches_its_record_and_describes_itself(name: str) -> None:
    rec = policies.record(name)
    assert rec["sha256"] == policies.file_sha256(policies.shipped_path(name))
    assert rec["command"].startswith("mela cotrain")
    assert len(rec["commit"]) >= 7
    actor, blob = load_policy(name)
    assert blob["meta"]["stage"] == "cotrain" and blob["actor_spec"]["arch"] == name
    assert blob["actor_spec"]["n_experts"] == 8
    assert load_any_policy(name).action_map.mapping == "joint-range"


@pytest.mark.parametrize("name", STAGE2)
def test_shipped_gated_policy_gets_up_and_trots(name: str) -> None:
    """From the prone pose with a goal 3 m ahead, one network stands up and trots towards it,
    seeing the goal at most ``goal_obs_max_m`` (1.5 m) away as its record says. Seeing the
    goal as it is, the shipped MELA policy covered 0.81 m in these 8 s, the MoE 1.79 m."""
    pol = load_any_policy(name)
    assert pol.goal_obs_max_m == 1.5
    env = LocomotionEnv("target-following", {"episode_s": 8.0})
    env.set_action_map(pol.action_map)
    env.set_goal_obs_max(pol.goal_obs_max_m)
    obs, _ = env.reset(seed=3, options={"pose": "prone", "yaw": 0.0, "goal": (3.0, 0.0)})
    start = env.physics.base_pos()[:2].copy()
    for _ in range(env.max_steps):
        a, _ = pol.act(obs, env)
        obs, _, _, trunc, _ = env.step(a)
        if trunc:
            break
    assert env.physics.tilt() < np.radians(30) and env.physics.base_height() > 0.38
    assert float(np.linalg.norm(env.physics.base_pos()[:2] - start)) > 1.2  # >= 0.15 m/s


def test_eval_without_policy_uses_the_shipped_mela_policy(tmp_path: Path) -> None:
    if "mela" not in policies.available():
        pytest.skip("no shipped mela policy in this install")
    import json

    from typer.testing import CliRunner

    from melacli.cli.app import app

    out = tmp_path / "e"
    args = ["eval", "--scenario", "box-impact", "--episodes", "1", "--out", str(out)]
    r = CliRunner().invoke(app, [*args, "--set", "episode_s=1"])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["policy"]["arch"] == "mela"
    assert summary["policy"]["spec"].endswith("mela.pt") or summary["policy"]["spec"] == "mela"


def test_robust_preset_continues_the_shipped_mela_policy() -> None:
    """``mela cotrain --preset robust`` works as typed: its inputs, shape and action mapping are
    the shipped ``mela`` policy's, and the continued actor acts as that policy does."""
    if "mela" not in policies.available():
        pytest.skip("no shipped mela policy in this install")
    import torch

    from melacli.env import layout
    from melacli.env.config import upgrade_env_dict
    from melacli.train.runconfig import load_run_config
    from melacli.train.stages import continued_actor

    cfg = load_run_config("cotrain", "robust")
    shipped, blob = load_policy("mela")
    # the env the shipped policy learned in, read as continuations read it (fields added since
    # at what they meant before them, or their defaults) ...
    stored = upgrade_env_dict(blob["config"]["env"])
    trained = type(cfg.env).model_validate(stored).model_dump(mode="json")
    mine = cfg.env.model_dump(mode="json")
    for key in ("randomize", "motor", "goal_obs_max_m"):  # ... but for what the preset changes
        trained.pop(key)
        mine.pop(key)
    assert mine == trained
    assert cfg.env.goal_obs_max_m == blob["meta"]["observation"]["goal_obs_max_m"] == 1.5
    actor, meta = continued_actor(cfg, Path(cfg.init or "mela"))
    assert meta["init"]["gate"] == "continued"
    obs = torch.randn(5, layout.OBS_DIM, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        a, b = actor(obs), shipped(obs)
    torch.testing.assert_close(a[0], b[0])
