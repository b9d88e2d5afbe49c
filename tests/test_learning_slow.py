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
