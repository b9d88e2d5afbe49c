"""Training runs end to end on tiny configs: run folder contents, exact checkpoint round trip,
exact resume, Ctrl-C, seeding, and the stage-2 initialisation from two stage-1 experts."""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import shutil
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from helpers_train import (
    assert_same_state,
    copy_run,
    interrupt_at,
    shared_run,
    shared_trainer,
    tiny_cfg,
    train_tiny,
)

from melacli import __version__, policies
from melacli.checkpoint import load_checkpoint, load_policy, save_policy
from melacli.env import layout, robot
from melacli.env.control import ActionMap
from melacli.errors import MelaError
from melacli.interface import make_meta
from melacli.nets import build_actor
from melacli.policies import file_sha256
from melacli.train.stages import continued_actor, cotrain, cotrain_actor, resume
from melacli.train.trainer import SAC_METRICS

LOSS_COLUMNS = list(SAC_METRICS)
EVAL_COLUMNS = ["eval/return", "eval/step_reward", "eval/success", "eval/length", "eval/stand_time"]


@pytest.fixture(autouse=True)
def _restore_torch_threads():
    """The trainer sets torch's thread count (train.torch_threads); put it back afterwards."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


def read_rows(run: Path) -> tuple[list[str], list[dict[str, str]]]:
    with open(run / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        return list(reader.fieldnames or []), rows


def deterministic_actions(actor: torch.nn.Module, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return torch.tanh(actor(obs)[0])


def probe_obs(n: int = 64, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).normal(size=(n, layout.OBS_DIM))).float()


# ------------------------------------------------------------------------------ run folder
def test_pretrain_run_folder_holds_every_artifact() -> None:
    run = shared_run("fall-recovery")
    for name in (
        "config.json",
        "meta.json",
        "metrics.csv",
        "checkpoint.pt",
        "policy.pt",
        "learning_curve.png",
    ):
        assert (run / name).is_file(), name
    assert not [p.name for p in run.iterdir() if ".tmp" in p.name], "temporary files left over"

    cfg = tiny_cfg("fall-recovery")
    assert json.loads((run / "config.json").read_text()) == cfg.model_dump(mode="json")

    meta = json.loads((run / "meta.json").read_text())
    assert meta["kind"] == "pretrain"
    assert meta["stage"] == "fall-recovery"
    assert meta["task"] == "fall-recovery"
    assert meta["mela_version"] == __version__
    obs = meta["observation"]
    assert obs["dim"] == layout.OBS_DIM
    assert obs["fields"] == {k: [s.start, s.stop] for k, s in layout.FIELDS.items()}
    assert len(obs["names"]) == layout.OBS_DIM
    act = meta["action"]
    assert act["dim"] == layout.ACT_DIM
    assert act["joints"] == list(robot.JOINT_NAMES)
    amap = ActionMap.from_config(None)  # the run used the default mapping (joint range)
    assert act["kind"] == "joint-range"
    np.testing.assert_array_equal(act["low_rad"], amap.low)
    np.testing.assert_array_equal(act["high_rad"], amap.high)
    spec = meta["actor"]
    assert spec["arch"] == "expert"
    assert spec["expert_hidden"] == [32, 32]
    assert spec == build_actor(**spec).spec

    cols, rows = read_rows(run)
    reward_cols = [c for c in cols if c.startswith("reward/")]
    assert reward_cols, "no reward term columns"
    assert cols == (
        ["samples", "wall_s", "samples_per_s", "peak_rss_mb", "updates", "episodes"]
        + ["train/return"]
        + ["train/length", "train/step_reward"]
        + reward_cols
        + LOSS_COLUMNS
        + EVAL_COLUMNS
    )
    assert not [c for c in cols if c.startswith("gate/")]
    assert [int(r["samples"]) for r in rows] == [100, 200, 300, 400]
    # updates are owed from the step that reaches the warmup (100), one per sample (2 envs);
    # they run while the envs take the next step (one step of lag), and the last ones are
    # flushed before the final row
    assert [int(r["updates"]) for r in rows] == [0, 100, 200, 302]
    for r in rows:
        cols_here = ["wall_s", "train/step_reward", *reward_cols]
        if int(r["updates"]) > 0:
            cols_here += LOSS_COLUMNS
        else:
            assert all(r[c] == "" for c in LOSS_COLUMNS), r["samples"]
        for c in cols_here:
            assert np.isfinite(float(r[c])), (r["samples"], c)
        evaluated = int(r["samples"]) % 200 == 0  # train.eval_every=200
        assert (r["eval/return"] != "") == evaluated, r["samples"]
    assert float(rows[-1]["eval/length"]) == 25  # a 1 s episode at 25 Hz

    png = (run / "learning_curve.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n")
    from PIL import Image

    with Image.open(run / "learning_curve.png") as im:
        im.verify()

    ckpt = load_checkpoint(run)
    assert ckpt["samples"] == 400
    assert ckpt["sac"]["n_updates"] == 302
    _, blob = load_policy(run)
    assert blob["meta"]["stage"] == "fall-recovery"
    assert blob["config"] == cfg.model_dump(mode="json")


def test_snapshots_keep_the_policy_on_the_way_and_do_not_change_the_run(tmp_path: Path) -> None:
    straight = shared_run("fall-recovery")
    run = tmp_path / "snap"
    # 150 and 300: between logs and checkpoints (every 100 and 200), so a snapshot is a step
    # of its own; 400 is the last step
    train_tiny("fall-recovery", run, "train.snapshot_every=150")
    snaps = sorted((run / "snapshots").iterdir(), key=lambda p: int(p.stem.split("-")[1]))
    assert [p.name for p in snaps] == ["policy-150.pt", "policy-300.pt"]
    _assert_same_training_state(load_checkpoint(straight), load_checkpoint(run))
    _assert_same_metrics(straight, run)
    final, _ = load_policy(run)
    weights = []
    for p in snaps:
        actor, blob = load_policy(p, expect_arch="expert")  # a policy file on its own
        assert blob["meta"]["samples"] == int(p.stem.split("-")[1])
        assert blob["meta"]["stage"] == "fall-recovery"
        weights.append(actor.state_dict())
    # the actor moved between the snapshots and after the last one
    for a, b in ((weights[0], weights[1]), (weights[1], final.state_dict())):
        assert any(not torch.equal(a[k], b[k]) for k in a)
    assert not (shared_run("fall-recovery") / "snapshots").exists()  # off by default


# ----------------------------------------------------------------------- checkpoint round trip
def test_load_policy_reproduces_the_trained_actor_exactly(tmp_path: Path) -> None:
    trainer = shared_trainer("fall-recovery")
    run = shared_run("fall-recovery")
    obs = torch.cat([probe_obs(), torch.as_tensor(load_checkpoint(run)["replay"]["obs"][:64])])
    want = deterministic_actions(trainer.actor, obs)

    actor, blob = load_policy(run)
    assert not actor.training
    assert torch.equal(deterministic_actions(actor, obs), want)
    assert_same_state(actor.state_dict(), trainer.actor.state_dict())

    # the policy file alone, away from its run folder, is enough
    alone = tmp_path / "elsewhere" / "expert.pt"
    alone.parent.mkdir()
    shutil.copy(run / "policy.pt", alone)
    actor2, blob2 = load_policy(alone, expect_arch="expert")
    assert torch.equal(deterministic_actions(actor2, obs), want)
    assert blob2["meta"] == blob["meta"]
    # and so is the SAC agent's own deterministic action
    assert np.array_equal(trainer.sac.act(obs.numpy(), deterministic=True), want.numpy())

    with pytest.raises(MelaError, match="expected 'mela'"):
        load_policy(alone, expect_arch="mela")


# ------------------------------------------------------------------------------------ resume
def _assert_same_training_state(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert a["samples"] == b["samples"]
    for k in ("actor", "critic", "critic_target"):
        assert_same_state(a["sac"][k], b["sac"][k])
    assert torch.equal(a["sac"]["log_alpha"], b["sac"]["log_alpha"])
    assert a["sac"]["n_updates"] == b["sac"]["n_updates"]
    assert a["sac"]["update_credit"] == b["sac"]["update_credit"]
    assert torch.equal(a["sac"]["generator"], b["sac"]["generator"])
    for opt in ("actor_opt", "critic_opt", "alpha_opt"):
        sa, sb = a["sac"][opt]["state"], b["sac"][opt]["state"]
        assert sa.keys() == sb.keys()
        for p in sa:
            assert_same_state(sa[p], sb[p])
    ra, rb = a["replay"], b["replay"]
    assert (ra["ptr"], ra["size"]) == (rb["ptr"], rb["size"])
    assert ra["rng"] == rb["rng"]
    for k in ("obs", "action", "reward", "next_obs", "done"):
        np.testing.assert_array_equal(ra[k], rb[k], err_msg=f"replay {k}")
    assert a["rng"] == b["rng"]
    va, vb = a["venv"], b["venv"]
    np.testing.assert_array_equal(va["obs"], vb["obs"])
    # the running (logged) return of the unfinished episodes: on an AVX2-only CPU (AMD EPYC)
    # a resume with env worker processes left it one ulp off (0.6118333920904455 against
    # ...456) while everything that trains (networks, optimisers, replay, RNGs, physics) was
    # bit for bit the same; the cause is not found
    np.testing.assert_allclose(va["episode_return"], vb["episode_return"], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(va["episode_length"], vb["episode_length"])
    for ea, eb in zip(va["envs"], vb["envs"]):
        np.testing.assert_array_equal(ea["physics"], eb["physics"])
        assert ea["rng"] == eb["rng"]
        assert (ea["t"], ea["steps"], ea["init_pose"]) == (eb["t"], eb["steps"], eb["init_pose"])


def _assert_same_metrics(a: Path, b: Path) -> None:
    """Every metrics column but the timings is the same, row by row."""
    cols_a, rows_a = read_rows(a)
    cols_b, rows_b = read_rows(b)
    assert cols_a == cols_b
    assert len(rows_a) == len(rows_b)
    for ra, rb in zip(rows_a, rows_b):
        for c in cols_a:
            if c not in ("wall_s", "samples_per_s", "peak_rss_mb"):
                assert ra[c] == rb[c], (ra["samples"], c)


# 0.84 s episodes (21 steps) so that both the interruption (150 steps) and the end of the
# short run (100 steps) fall in the middle of episodes; 300 is not a checkpoint boundary.
MID_EPISODE = "env.episode_s=0.84"
# random warmup actions until 250 samples: the short run (200) stops in the warmup
RESUME = (MID_EPISODE, "sac.warmup=250")


@pytest.mark.parametrize("how", ["sigint", "extend"])
def test_resume_continues_the_run_exactly(tmp_path: Path, how: str) -> None:
    straight = shared_run("fall-recovery", *RESUME)
    run = tmp_path / "b"
    if how == "sigint":  # Ctrl-C at 300 of 400 samples
        res = train_tiny("fall-recovery", run, *RESUME, report=interrupt_at(300))
        assert res.interrupted and res.samples == 300
    else:  # a shorter run whose total_samples is then raised to the straight run's
        res = train_tiny("fall-recovery", run, *RESUME, "train.total_samples=200")
        assert not res.interrupted and res.samples == 200
        cfg = json.loads((run / "config.json").read_text())
        cfg["train"]["total_samples"] = 400
        (run / "config.json").write_text(json.dumps(cfg))
    assert load_checkpoint(run)["samples"] == res.samples

    res = resume(run)
    assert res.samples == 400 and not res.interrupted
    _assert_same_training_state(load_checkpoint(straight), load_checkpoint(run))
    _assert_same_metrics(straight, run)
    a, _ = load_policy(straight)
    b, _ = load_policy(run)
    assert_same_state(a.state_dict(), b.state_dict())


def test_ctrl_c_saves_a_resumable_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    before = signal.getsignal(signal.SIGINT)
    # interrupted at 100 samples, before the first periodic checkpoint (200)
    res = train_tiny("fall-recovery", run, "train.total_samples=200", report=interrupt_at(100))
    assert signal.getsignal(signal.SIGINT) is before, "SIGINT handler not restored"
    assert res.interrupted
    assert res.samples == 100
    assert res.run_dir == run
    ckpt = load_checkpoint(run)
    assert ckpt["samples"] == 100
    actor, _ = load_policy(run)
    assert_same_state(actor.state_dict(), ckpt["sac"]["actor"])
    _, rows = read_rows(run)
    assert [int(r["samples"]) for r in rows] == [100]

    res = resume(run)
    assert not res.interrupted and res.samples == 200
    assert load_checkpoint(run)["samples"] == 200
    _, rows = read_rows(run)
    assert [int(r["samples"]) for r in rows] == [100, 200]


def test_resume_of_a_folder_without_checkpoint_is_a_clear_error(tmp_path: Path) -> None:
    run = copy_run(shared_run("fall-recovery"), tmp_path / "run")
    (run / "checkpoint.pt").unlink()
    with pytest.raises(MelaError, match="--resume: .* no checkpoint.pt"):
        resume(run)
    with pytest.raises(MelaError, match="--resume: .* no meta.json"):
        resume(tmp_path / "missing")


# ----------------------------------------------------------------------------------- seeding
SHORT = "train.total_samples=200"


def test_same_seed_gives_the_same_run(tmp_path: Path) -> None:
    a = shared_run("fall-recovery", SHORT)
    train_tiny("fall-recovery", tmp_path / "b", SHORT)
    _assert_same_metrics(a, tmp_path / "b")
    _assert_same_training_state(load_checkpoint(a), load_checkpoint(tmp_path / "b"))


def test_env_threads_do_not_change_the_run(tmp_path: Path) -> None:
    a = shared_run("fall-recovery", SHORT)
    train_tiny("fall-recovery", tmp_path / "b", SHORT, "train.n_threads=2")
    _assert_same_training_state(load_checkpoint(a), load_checkpoint(tmp_path / "b"))


def test_env_worker_processes_do_not_change_the_run(tmp_path: Path) -> None:
    a = shared_run("fall-recovery", SHORT)
    train_tiny("fall-recovery", tmp_path / "b", SHORT, "train.env_processes=2")
    _assert_same_training_state(load_checkpoint(a), load_checkpoint(tmp_path / "b"))
    _assert_same_metrics(a, tmp_path / "b")


@pytest.mark.parametrize("updates_per_step", ["1.0", "0.375"])
def test_learner_thread_does_not_change_the_run(tmp_path: Path, updates_per_step: str) -> None:
    """Updates in the learner thread (queued behind the running ones, the acting copy taken
    between them) give the run of updates made in place; at 0.375 updates per sample some
    steps owe none, so the queue empties and refills."""
    ups = f"sac.updates_per_step={updates_per_step}"
    train_tiny("fall-recovery", tmp_path / "a", SHORT, ups)
    train_tiny("fall-recovery", tmp_path / "b", SHORT, ups, "train.overlap=false")
    _assert_same_training_state(load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b"))
    _assert_same_metrics(tmp_path / "a", tmp_path / "b")


def test_ctrl_c_with_env_worker_processes_resumes_exactly(tmp_path: Path) -> None:
    """Ctrl-C reaches the whole process group: the workers ignore it, so the interrupted run
    can still save their env states."""
    straight = shared_run("fall-recovery", *RESUME)
    run = tmp_path / "b"
    to_self = interrupt_at(300)

    def ctrl_c(row: dict) -> None:
        if row["samples"] == 300:
            workers = multiprocessing.active_children()
            assert len(workers) == 2
            for p in workers:
                os.kill(p.pid, signal.SIGINT)
        to_self(row)

    res = train_tiny("fall-recovery", run, *RESUME, "train.env_processes=2", report=ctrl_c)
    assert res.interrupted and res.samples == 300
    res = resume(run)
    assert res.samples == 400
    _assert_same_training_state(load_checkpoint(straight), load_checkpoint(run))


def test_different_seeds_give_different_runs(tmp_path: Path) -> None:
    a = shared_run("fall-recovery", SHORT)
    train_tiny("fall-recovery", tmp_path / "b", SHORT, "train.seed=1")
    _, rows_a = read_rows(a)
    _, rows_b = read_rows(tmp_path / "b")
    for c in ("loss/critic", "loss/actor", "train/step_reward"):
        assert [r[c] for r in rows_a] != [r[c] for r in rows_b], c
    pa, pb = load_policy(a)[0].state_dict(), load_policy(tmp_path / "b")[0].state_dict()
    assert all(not torch.equal(pa[k], pb[k]) for k in pa if k.endswith("weight"))
    ra, rb = load_checkpoint(a)["replay"], load_checkpoint(tmp_path / "b")["replay"]
    assert not np.array_equal(ra["action"], rb["action"])


# ------------------------------------------------------------------------ stage-2 initialisation
def _expert_policy(folder: Path, stage: str, seed: int) -> Path:
    """A stage-1 run folder holding only policy.pt of a random (32, 32) expert."""
    cfg = tiny_cfg(stage)
    actor = build_actor("expert", expert_hidden=(32, 32), seed=seed)
    meta = make_meta("pretrain", stage, cfg.model_dump(mode="json"), actor.spec)
    folder.mkdir(parents=True)
    save_policy(folder / "policy.pt", actor, meta, cfg.model_dump(mode="json"))
    return folder


@pytest.fixture(scope="module")
def experts(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("experts")
    return _expert_policy(root / "fall", "fall-recovery", 1), _expert_policy(
        root / "trot", "trotting", 2
    )


@pytest.mark.parametrize("arch", ["mela", "moe"])
@pytest.mark.parametrize("n", [4, 8])
def test_cotrain_actor_copies_half_the_experts_from_each(
    experts: tuple[Path, Path], arch: str, n: int
) -> None:
    fall, trot = experts
    cfg = tiny_cfg("cotrain", f'architecture="{arch}"', f"experts={n}")
    actor, meta = cotrain_actor(cfg, fall, trot)
    assert actor.spec["arch"] == arch and actor.spec["n_experts"] == n
    src = {"fall": load_policy(fall)[0].net, "trot": load_policy(trot)[0].net}
    bank = actor.experts
    for k in range(n):
        net = src["fall" if k < n // 2 else "trot"]
        other = src["trot" if k < n // 2 else "fall"]
        for i, layer in enumerate(net.layers):
            assert torch.equal(bank.weights[i][k], layer.weight.T), (k, i)
            assert torch.equal(bank.biases[i][k], layer.bias), (k, i)
        assert not torch.equal(bank.weights[0][k], other.layers[0].weight.T)
        # the bank's copy behaves as the stage-1 expert
        x = probe_obs(8)[:, layout.EXPERT_SLICE]
        with torch.no_grad():
            assert torch.equal(bank.expert(k)(x), net(x))
    assert meta["init"]["experts_from_fall_recovery"] == list(range(n // 2))
    assert meta["init"]["experts_from_trotting"] == list(range(n // 2, n))
    assert meta["init"]["fall_recovery"] == str(fall.resolve())
    assert meta["init"]["trotting_sha256"] == file_sha256(trot / "policy.pt")
    # the gate keeps the seeded random initialisation: same seed, same gate
    again, _ = cotrain_actor(cfg, fall, trot)
    assert_same_state(again.gate.state_dict(), actor.gate.state_dict())


def test_cotrain_actor_rejects_odd_n_swapped_stages_and_other_sizes(
    experts: tuple[Path, Path],
) -> None:
    fall, trot = experts
    with pytest.raises(MelaError, match="experts: 5 must be even"):
        cotrain_actor(tiny_cfg("cotrain", "experts=5"), fall, trot)
    cfg = tiny_cfg("cotrain", "experts=4")
    with pytest.raises(MelaError, match="--fall-recovery: .*'trotting' expert"):
        cotrain_actor(cfg, trot, fall)
    with pytest.raises(MelaError, match="--trotting: .*'fall-recovery' expert"):
        cotrain_actor(cfg, fall, fall)
    with pytest.raises(MelaError, match="sac.actor_hidden"):
        cotrain_actor(tiny_cfg("cotrain", "experts=4", "sac.actor_hidden=[16,16]"), fall, trot)
    with pytest.raises(MelaError, match="--trotting: .*no such run folder"):
        cotrain_actor(cfg, fall, trot.parent / "missing")


def test_cotrain_actor_with_experts_that_see_the_goal_and_a_gate_that_sees_the_joints(
    experts: tuple[Path, Path],
) -> None:
    """``sac.expert_obs`` adds the goal to the experts' inputs and ``sac.gate_obs`` the joint
    positions to the gate's: the stage-1 experts load with zero weights from the goal, so every
    slot acts as its stage-1 expert whatever the goal; the spec records the new inputs."""
    fall, trot = experts
    cfg = tiny_cfg(
        "cotrain",
        "experts=4",
        "sac.expert_obs=joint_pos,gravity,ang_vel,lin_vel,phase,goal",
        'sac.gate_obs=["joint_pos", "gravity", "ang_vel", "lin_vel", "goal"]',
    )
    actor, _ = cotrain_actor(cfg, fall, trot)
    assert actor.spec["expert_index"] == list(range(25))
    assert actor.spec["gate_index"] == list(range(21)) + [23, 24]
    obs = probe_obs(8)
    far = obs.clone()
    far[:, layout.FIELDS["goal"]] = torch.tensor([4.0, -3.0])
    for k, src in ((0, fall), (3, trot)):
        net = load_policy(src)[0].net
        with torch.no_grad():
            ref = net(obs[:, layout.EXPERT_SLICE])
            torch.testing.assert_close(actor.experts.expert(k)(obs), ref, atol=1e-5, rtol=1e-5)
            torch.testing.assert_close(actor.experts.expert(k)(far), ref, atol=1e-5, rtol=1e-5)
    assert actor.gate_in(obs).shape == (8, 23)
    with pytest.raises(MelaError, match="sac.gate_obs"):
        tiny_cfg("cotrain", "sac.gate_obs=height")


def test_policy_files_record_how_far_they_see_their_goal() -> None:
    """``env.goal_obs_max_m`` goes into a policy's observation record; a file's record wins
    over its config, and a file from before the key sees its goal as it is (0)."""
    from melacli.interface import policy_goal_obs_max

    cfg = tiny_cfg("cotrain", "env.goal_obs_max_m=1.5")
    expert = build_actor("expert", expert_hidden=(8, 8), seed=0)
    meta = make_meta("cotrain", "target-following", cfg.model_dump(mode="json"), expert.spec)
    assert meta["observation"]["goal_obs_max_m"] == 1.5
    assert policy_goal_obs_max({"meta": meta}) == 1.5
    assert policy_goal_obs_max({"meta": {}, "config": {"env": {"goal_obs_max_m": 2.0}}}) == 2.0
    assert policy_goal_obs_max({"meta": {"observation": {"goal_obs_max_m": 1.0}}}) == 1.0
    assert policy_goal_obs_max({"meta": {}, "config": {}}) == 0.0


def test_cotrain_actor_holds_a_heading_holding_trotting_experts_goal_ahead(
    experts: tuple[Path, Path], tmp_path: Path
) -> None:
    """A trotting expert that saw a goal 2 m ahead (``env.trot_goal_m``) loads into the
    paper's 23 expert inputs as itself with the goal held at (2, 0) (on course), and into
    inputs with the goal as itself; its meta records the goal ahead."""
    from melacli.interface import policy_trot_goal

    fall, _ = experts
    wide = ["sac.expert_obs=joint_pos,gravity,ang_vel,lin_vel,phase,goal", "env.trot_goal_m=2.0"]
    cfg = tiny_cfg("trotting", *wide)
    expert = build_actor("expert", expert_hidden=(32, 32), seed=3, expert_index=list(range(25)))
    meta = make_meta("pretrain", "trotting", cfg.model_dump(mode="json"), expert.spec)
    assert meta["observation"]["trot_goal_m"] == 2.0
    (tmp_path / "trot").mkdir()
    save_policy(tmp_path / "trot" / "policy.pt", expert, meta, cfg.model_dump(mode="json"))
    assert policy_trot_goal(load_policy(tmp_path / "trot")[1]) == 2.0
    obs = probe_obs(8)
    on_course = obs.clone()
    on_course[:, layout.FIELDS["goal"]] = torch.tensor([2.0, 0.0])
    with torch.no_grad():
        want = expert.net(on_course[:, :25])
        actor, _ = cotrain_actor(tiny_cfg("cotrain", "experts=4"), fall, tmp_path / "trot")
        assert actor.spec["expert_index"] == list(range(23))
        torch.testing.assert_close(
            actor.experts.expert(3)(obs[:, layout.EXPERT_SLICE]), want, atol=1e-5, rtol=1e-5
        )
        actor, _ = cotrain_actor(tiny_cfg("cotrain", "experts=4", wide[0]), fall, tmp_path / "trot")
        torch.testing.assert_close(
            actor.experts.expert(3)(obs), expert.net(obs[:, :25]), atol=1e-5, rtol=1e-5
        )


def test_tiny_cotrain_run_logs_the_gate(tmp_path: Path) -> None:
    fall = shared_run("fall-recovery")  # a trained stage-1 run folder
    trot = shared_run("trotting", SHORT)
    cfg = tiny_cfg("cotrain", "experts=4", 'architecture="mela"', SHORT)
    res = cotrain(cfg, fall, trot, tmp_path, tmp_path / "co")
    assert res.samples == 200 and not res.interrupted
    meta = json.loads((tmp_path / "co" / "meta.json").read_text())
    assert meta["kind"] == "cotrain" and meta["task"] == "target-following"
    assert meta["init"]["experts_from_trotting"] == [2, 3]
    cols, rows = read_rows(tmp_path / "co")
    gate_cols = ["gate/w0", "gate/w1", "gate/w2", "gate/w3", "gate/entropy"]
    assert set(gate_cols) <= set(cols)
    assert [int(r["samples"]) for r in rows] == [100, 200]
    for r in rows:
        w = [float(r[f"gate/w{i}"]) for i in range(4)]
        assert sum(w) == pytest.approx(1.0, abs=1e-5)
        assert 0.0 <= float(r["gate/entropy"]) <= float(r["gate/entropy_max"]) + 1e-6
        assert float(r["gate/entropy_max"]) == pytest.approx(np.log(4), rel=1e-5)
    actor, blob = load_policy(tmp_path / "co", expect_arch="mela")
    assert blob["meta"]["kind"] == "cotrain"
    assert actor.spec["n_experts"] == 4


def test_cotrain_init_continues_a_gated_policy_and_checks_its_shape(tmp_path: Path) -> None:
    """``init`` (``--init``) starts stage 2 from a trained gated policy as it is: the same
    weights before any update, the new config's exploration bounds, and the source recorded."""
    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", SHORT)
    cfg = tiny_cfg("cotrain", "experts=4", 'architecture="mela"', SHORT)
    first = tmp_path / "co"
    cotrain(cfg, fall, trot, tmp_path, first)
    src, _ = load_policy(first)
    more = tiny_cfg(
        "cotrain",
        "experts=4",
        'architecture="mela"',
        SHORT,
        "sac.log_std_min=-4.5",
        f'init="{first}"',
    )
    actor, meta = continued_actor(more, first)
    assert_same_state(actor.state_dict(), src.state_dict())
    assert actor.spec["log_std_min"] == -4.5
    assert meta["init"]["continued_from"] == str((first / "policy.pt").resolve())
    res = cotrain(more, fall, trot, tmp_path, tmp_path / "co2")  # init from the config
    assert res.samples == 200
    saved = json.loads((tmp_path / "co2" / "meta.json").read_text())
    assert saved["init"]["gate"] == "continued"
    with pytest.raises(MelaError, match="--init: .* n_experts 4 .* 8"):
        continued_actor(tiny_cfg("cotrain", "experts=8", SHORT), first)
    with pytest.raises(MelaError, match="--init: .* arch 'mela' .* 'moe'"):
        continued_actor(tiny_cfg("cotrain", "experts=4", 'architecture="moe"', SHORT), first)
    with pytest.raises(MelaError, match=r"sac.expert_obs: .* reads \['joint_pos'.*'phase'\]"):
        continued_actor(
            tiny_cfg("cotrain", "experts=4", SHORT, "sac.expert_obs=joint_pos,phase,goal"), first
        )


def test_cotrain_init_trains_in_the_continued_policys_env_unless_told_otherwise(
    tmp_path: Path,
) -> None:
    """With ``init`` the env resolves from the continued policy's recorded training env
    (``init_env = "continued"``): its settings carry over, ``--set`` still wins, the goal cap
    recorded in its observation layout is kept, and ``init_env=defaults`` gives the stage's
    defaults. A stage-1 policy is refused in one line."""
    import torch

    from melacli.checkpoint import atomic_torch_save

    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", SHORT)
    first = tmp_path / "co"
    cotrain(
        tiny_cfg("cotrain", "experts=4", SHORT, "env.goal_speed=0.7", "env.gait.spin_rate=1.3"),
        fall,
        trot,
        tmp_path,
        first,
    )
    default = tiny_cfg("cotrain", "experts=4", SHORT)
    assert default.env.goal_speed != 0.7 and default.env.gait.spin_rate != 1.3
    more = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{first}"')
    assert more.env.goal_speed == 0.7 and more.env.gait.spin_rate == 1.3
    told = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{first}"', "env.goal_speed=0.2")
    assert told.env.goal_speed == 0.2 and told.env.gait.spin_rate == 1.3
    fresh = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{first}"', "init_env=defaults")
    assert fresh.env == default.env
    blob = torch.load(first / "policy.pt", weights_only=False)
    blob["meta"]["observation"]["goal_obs_max_m"] = 1.5  # as ``ship amend --goal-obs-max``
    atomic_torch_save(tmp_path / "capped.pt", blob)
    capped = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{tmp_path / "capped.pt"}"')
    assert capped.env.goal_obs_max_m == 1.5 and capped.env.goal_speed == 0.7
    with pytest.raises(MelaError, match="--init: .* holds a 'expert' policy, not a gated one"):
        tiny_cfg("cotrain", "experts=4", SHORT, f'init="{fall}"')


def test_cotrain_init_carry_starts_from_the_runs_critics_temperature_and_replay(
    tmp_path: Path,
) -> None:
    """``init_carry`` takes the critics, the temperature and the replay of the ``--init`` run's
    checkpoint instead of fresh ones; with updates held back by the warm-up, the new run's
    checkpoint still holds them exactly, and its meta says what was carried."""
    from melacli.train.stages import _carried_state
    from melacli.train.trainer import Trainer

    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", SHORT)
    first = tmp_path / "co"
    cotrain(
        tiny_cfg("cotrain", "experts=4", SHORT, "sac.init_alpha=0.2"), fall, trot, tmp_path, first
    )
    src = load_checkpoint(first)["sac"]
    assert float(src["log_alpha"].exp()) != pytest.approx(0.05)  # it learned its own alpha
    carry = 'init_carry=["critics","temperature","replay"]'
    more = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{first}"', carry, "sac.init_alpha=0.05")
    state = _carried_state(more, first)
    actor, _ = continued_actor(more, first)
    trainer = Trainer(more, actor, tmp_path / "t", "cotrain", "cotrain")
    try:
        got = trainer.carry(state, list(more.init_carry))
        assert_same_state(trainer.sac.critic.state_dict(), src["critic"])
        assert_same_state(trainer.sac.critic_target.state_dict(), src["critic_target"])
        assert float(trainer.sac.alpha.log()) == pytest.approx(float(src["log_alpha"]))
        rep = state["replay"]
        assert got["replay_transitions"] == len(trainer.replay) == int(rep["size"])
        order = np.roll(np.arange(int(rep["size"])), -int(rep["ptr"]))
        assert np.array_equal(trainer.replay.data["reward"], np.asarray(rep["reward"])[order])
    finally:
        trainer.close()
    held = tiny_cfg(
        "cotrain",
        "experts=4",
        SHORT,
        f'init="{first}"',
        'init_carry=["critics"]',
        "sac.warmup=100000",
    )
    cotrain(held, fall, trot, tmp_path, tmp_path / "co2")
    after = load_checkpoint(tmp_path / "co2")["sac"]
    assert_same_state(after["critic"], src["critic"])  # no update ran: still the carried ones
    assert float(after["log_alpha"].exp()) == pytest.approx(held.sac.init_alpha)  # not carried
    carried = json.loads((tmp_path / "co2" / "meta.json").read_text())["init"]["carried"]
    assert carried["parts"] == ["critics"] and carried["from_samples"] == 200


def test_cotrain_init_carry_needs_a_cotrain_run_folder(tmp_path: Path) -> None:
    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", SHORT)
    first = tmp_path / "co"
    cotrain(tiny_cfg("cotrain", "experts=4", SHORT), fall, trot, tmp_path, first)
    carry = 'init_carry=["critics"]'
    with pytest.raises(MelaError, match="init_carry: .* no --init run"):
        cotrain(
            tiny_cfg("cotrain", "experts=4", SHORT, carry), fall, trot, tmp_path, tmp_path / "a"
        )
    with pytest.raises(MelaError, match="init_carry: .* not a run folder with a checkpoint.pt"):
        cfg = tiny_cfg("cotrain", "experts=4", SHORT, f'init="{first / "policy.pt"}"', carry)
        cotrain(cfg, fall, trot, tmp_path, tmp_path / "b")
    with pytest.raises(MelaError, match="init_carry: .* sac.critic_hidden"):
        cfg = tiny_cfg(
            "cotrain", "experts=4", SHORT, f'init="{first}"', carry, "sac.critic_hidden=[16,16]"
        )
        cotrain(cfg, fall, trot, tmp_path, tmp_path / "c")
    assert not (tmp_path / "c").exists()  # the failed run's folder is removed
    assert tiny_cfg("cotrain", "init_carry=critics,replay").init_carry == ("critics", "replay")
    with pytest.raises(MelaError, match="init_carry: names a part twice"):
        tiny_cfg("cotrain", 'init_carry=["replay","replay"]')
    with pytest.raises(MelaError, match="init_carry.0: Input should be 'critics'"):
        tiny_cfg("cotrain", "init_carry=critic")


@pytest.mark.parametrize("arch", ["mela", "moe"])
def test_cotrain_resume_continues_the_run_exactly(tmp_path: Path, arch: str) -> None:
    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", SHORT)
    extra = ("experts=4", f'architecture="{arch}"', SHORT, "train.log_every=50", MID_EPISODE)
    cotrain(tiny_cfg("cotrain", *extra), fall, trot, tmp_path, tmp_path / "a")
    cfg = tiny_cfg("cotrain", *extra)
    res = cotrain(cfg, fall, trot, tmp_path, tmp_path / "b", report=interrupt_at(150))
    assert res.interrupted and res.samples == 150
    res = resume(tmp_path / "b")
    assert res.samples == 200 and not res.interrupted
    meta = json.loads((tmp_path / "b" / "meta.json").read_text())
    assert meta["init"]["experts_from_fall_recovery"] == [0, 1]
    _assert_same_training_state(load_checkpoint(tmp_path / "a"), load_checkpoint(tmp_path / "b"))
    _assert_same_metrics(tmp_path / "a", tmp_path / "b")


def test_cotrain_records_shipped_experts_by_name_and_checks_their_hash(
    experts: tuple[Path, Path], tmp_path: Path
) -> None:
    """A run from the shipped experts records their names (any install resolves them) and
    hashes; the analyses skip a recorded expert whose file has changed since."""
    from melacli.analysis.rollout import pretrained_experts
    from melacli.train.runconfig import load_run_config

    cfg = load_run_config("cotrain", "paper", [])  # the shipped experts' layer sizes
    _, meta = cotrain_actor(cfg, Path("fall-recovery"), Path("trotting"))
    init = meta["init"]
    assert init["fall_recovery"] == "fall-recovery" and init["trotting"] == "trotting"
    assert init["trotting_sha256"] == file_sha256(policies.shipped_path("trotting"))

    class Source:
        blob = {"meta": {"init": init}}

    got, notes = pretrained_experts(Source())  # type: ignore[arg-type]
    assert set(got) == {"fall_recovery", "trotting"} and notes == []
    fall, _ = experts
    Source.blob = {"meta": {"init": {**init, "fall_recovery": str(fall)}}}
    got, notes = pretrained_experts(Source())  # type: ignore[arg-type]
    assert set(got) == {"trotting"} and "sha256 differs" in notes[0]
