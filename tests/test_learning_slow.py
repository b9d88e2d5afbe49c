"""Learning checks too long for the default run (``python -m pytest -m slow``; ~20 min on 2 cores).

The quick fall-recovery preset must give an expert that stands up from the supine and side poses
in at least half of the seeded episodes, where the untrained policy never does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from melacli.checkpoint import load_policy
from melacli.env.locomotion import LocomotionEnv
from melacli.eval.episodes import run_episode
from melacli.nets import build_actor
from melacli.train.runconfig import load_run_config
from melacli.train.stages import pretrain

HARD_POSES = ("supine", "left-side", "right-side")


def stand_up_rate(actor: torch.nn.Module, seeds: int = 4) -> float:
    env = LocomotionEnv("fall-recovery")

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            mean = actor(torch.as_tensor(obs).unsqueeze(0))[0]
        return torch.tanh(mean)[0].numpy().astype(np.float64)

    ok = [
        run_episode(env, policy, 100 + s, {"pose": pose}).success
        for pose in HARD_POSES
        for s in range(seeds)
    ]
    return float(np.mean(ok))


@pytest.mark.slow
def test_quick_fall_recovery_preset_learns_to_stand_up(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    assert stand_up_rate(build_actor("expert", seed=0)) == 0.0
    cfg = load_run_config("fall-recovery", "quick")
    res = pretrain("fall-recovery", cfg, tmp_path, out=tmp_path / "run")
    actor, _ = load_policy(res.run_dir)
    assert stand_up_rate(actor) >= 0.5


@pytest.mark.slow
def test_quick_trotting_preset_learns_to_trot(tmp_path: Path) -> None:
    """The quick trotting preset (reference initialisation, then SAC; ~25 min) trots on flat
    ground: no fall, at least 0.2 m/s forward, diagonal feet in phase, and holds its heading
    (two seeds of the preset: 6.7 and 4.3 deg mean drift over 20 s; 15 deg is the issue's bar)."""
    from melacli.eval.runner import evaluate

    torch.set_num_threads(1)
    cfg = load_run_config("trotting", "quick")
    res = pretrain("trotting", cfg, tmp_path, out=tmp_path / "run")
    flat = evaluate("flat", str(res.run_dir), 4, 1, 0, [], tmp_path / "eval").summary
    sc = flat["scenarios"]["flat"]
    assert sc["successes"] >= 3
    assert sc["metrics"]["falls"]["total"] == 0
    assert sc["metrics"]["forward_speed_m_s"]["mean"] >= 0.2
    assert sc["metrics"]["diagonal_corr"]["mean"] >= 0.5
    assert sc["metrics"]["heading_drift_abs_deg"]["mean"] < 15.0


@pytest.mark.slow
def test_quick_cotrain_preset_keeps_the_gate_spread_and_gets_up_and_trots(tmp_path: Path) -> None:
    """The quick stage-2 preset (~30 min) from the shipped experts: the gate neither collapses
    onto one expert nor stays uniform, and one network stands up from a prone start and then
    trots on flat ground."""
    from melacli.checkpoint import resolve_policy_file
    from melacli.eval.runner import evaluate
    from melacli.train.metrics import read_metrics
    from melacli.train.stages import cotrain

    torch.set_num_threads(1)
    cfg = load_run_config("cotrain", "quick")
    res = cotrain(
        cfg,
        resolve_policy_file("fall-recovery"),
        resolve_policy_file("trotting"),
        tmp_path,
        out=tmp_path / "run",
    )
    cols = read_metrics(res.run_dir / "metrics.csv")
    assert 0.3 < cols["gate/entropy"][-1] < 0.95 * cols["gate/entropy_max"][-1]
    assert cols["gate/top_share"][-1] < 0.95
    flat = evaluate(
        "flat", str(res.run_dir), 4, 1, 0, ["pose=prone", "episode_s=12"], tmp_path / "eval"
    ).summary["scenarios"]["flat"]
    # this preset's seed-0 run at 7270b8a (the faster trotting expert, gate prior 5, 75k
    # samples, 8 min): gate entropy 0.52 of 2.08 nats, top share 0.84; in these 4 episodes
    # posture restored in 0.20 s, trotting 0.72-1.16 s later, upright, at 0.33-0.38 m/s.
    # The seed-0 run at e6ab1e1 (the turning-copy recipe, 75k samples): gate entropy
    # 0.42 of 2.08 nats, top share 0.89 (seed 2, the mela shipped then: 0.51, 0.86), and in these 4
    # episodes posture restored in 0.20-0.24 s, trotting 0.40-1.08 s later, upright at the end,
    # 0.14, 0.34, 0.35, 0.36 m/s (3 of 4 at >= 0.15: at the threshold); the preset
    # before it (co-nA, at 35b6400, 150k) restored posture in these 4 episodes in 0.24 s and
    # trotted 0.52-1.2 s later at 0.35-0.40 m/s, its gate at 1.02 nats, top share 0.56
    ok = [
        e["restore_s"] is not None
        and e["resume_s"] is not None
        and e["ends_upright"]
        and e["forward_speed_m_s"] >= 0.15
        for e in flat["per_episode"]
    ]
    assert sum(ok) >= 3
