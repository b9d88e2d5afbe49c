"""Time to a skill: Stable-Baselines3's SAC (its defaults) against mela's quick trotting preset.

Trains SB3 SAC with its default hyper-parameters (lr 3e-4, buffer 1e6, batch 256, tau 0.005,
gamma 0.99, 100 warm-up steps, one update per step, 2x256 networks) on mela's trotting env with
the same action parametrisation and observation as the quick preset, for the same wall-clock
time as a given mela run took, then evaluates both on ``flat`` the same way (``mela eval``,
20 s episodes, same seeds). The SB3 actor (2x256 ReLU, tanh-squashed Gaussian) is written as a
mela expert ``policy.pt`` (its mean head copied exactly), so one evaluation code path judges both.

    python benchmarks/trotting_vs_sb3.py --mela-run runs/trot --out runs/sb3-trot

Prints one table row per learner (samples, minutes, flat success with its Wilson interval,
forward speed) and writes ``comparison.json`` in ``--out``. Resumable: an SB3 run already in
``--out`` (``sb3_policy.pt``) is only evaluated again.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np
import torch


def mela_wall_minutes(run: Path) -> tuple[float, int]:
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    return float(rows[-1]["wall_s"]) / 60.0, int(rows[-1]["samples"])


def train_sb3(preset: str, minutes: float, out: Path, seed: int) -> tuple[Path, int, float]:
    """SB3 SAC with defaults on mela's trotting env for ``minutes`` of wall time; returns the
    converted policy file, the samples collected and the minutes taken."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from melacli import __version__
    from melacli.checkpoint import make_meta, save_policy
    from melacli.env.locomotion import LocomotionEnv
    from melacli.nets import build_actor
    from melacli.train.runconfig import load_run_config

    cfg = load_run_config("trotting", preset)
    env = LocomotionEnv("trotting", cfg.env)
    deadline = time.perf_counter() + minutes * 60.0

    class Deadline(BaseCallback):
        def _on_step(self) -> bool:
            return time.perf_counter() < deadline

    t0 = time.perf_counter()
    model = SAC("MlpPolicy", env, seed=seed, device="cpu", verbose=0)
    model.learn(total_timesteps=10_000_000, callback=Deadline(), progress_bar=False)
    took = (time.perf_counter() - t0) / 60.0
    samples = int(model.num_timesteps)
    env.close()

    # SB3 actor: latent_pi (Linear-ReLU-Linear-ReLU) -> mu; the mela expert: 23 inputs (the
    # goal entries SB3 sees are 0 in the trotting task), last layer [mean, raw log-std].
    actor = build_actor("expert", log_std_min=cfg.sac.log_std_min, log_std_max=cfg.sac.log_std_max)
    pi = model.actor
    lin = [m for m in pi.latent_pi if isinstance(m, torch.nn.Linear)]
    layers = actor.net.layers
    with torch.no_grad():
        layers[0].weight.copy_(lin[0].weight[:, :23])
        layers[0].bias.copy_(lin[0].bias)
        layers[1].weight.copy_(lin[1].weight)
        layers[1].bias.copy_(lin[1].bias)
        layers[2].weight.zero_()
        layers[2].bias.zero_()
        layers[2].weight[:12].copy_(pi.mu.weight)
        layers[2].bias[:12].copy_(pi.mu.bias)
    config = cfg.model_dump(mode="json")
    meta = make_meta("pretrain", "trotting", config, actor.spec) | {
        "learner": f"stable-baselines3 SAC defaults (mela {__version__})",
        "samples": samples,
    }
    path = out / "sb3_policy.pt"
    save_policy(path, actor, meta, config)
    (out / "sb3_run.json").write_text(json.dumps({"samples": samples, "minutes": took}))
    return path, samples, took


def flat(policy: str, episodes: int, workers: int, out: Path) -> dict:
    from melacli.eval.runner import evaluate

    res = evaluate("flat", policy, episodes, workers, 0, ["episode_s=20"], out, False, None)
    sc = res.summary["scenarios"]["flat"]
    m = sc["metrics"]
    return {
        "success": sc["successes"],
        "episodes": sc["episodes"],
        "ci95": sc["success_ci95"],
        "speed_m_s": m.get("forward_speed_m_s", {}).get("mean"),
        "falls": m["falls"]["total"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mela-run", type=Path, required=True, help="a finished quick trotting run")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--preset", default="quick", help="trotting preset giving env and action")
    ap.add_argument("--minutes", type=float, default=None, help="default: the mela run's")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(torch.get_num_threads())
    mela_min, mela_samples = mela_wall_minutes(a.mela_run)
    minutes = a.minutes if a.minutes is not None else mela_min
    pol = a.out / "sb3_policy.pt"
    if pol.exists():
        info = json.loads((a.out / "sb3_run.json").read_text())
        samples, took = int(info["samples"]), float(info["minutes"])
    else:
        pol, samples, took = train_sb3(a.preset, minutes, a.out, a.seed)
    rows = {
        "mela": {"samples": mela_samples, "minutes": mela_min}
        | flat(str(a.mela_run), a.episodes, a.workers, a.out / "eval-mela"),
        "sb3": {"samples": samples, "minutes": took}
        | flat(str(pol), a.episodes, a.workers, a.out / "eval-sb3"),
    }
    (a.out / "comparison.json").write_text(json.dumps(rows, indent=1))
    print("learner  samples   minutes  flat success (95% CI)     speed m/s  falls")
    for k, r in rows.items():
        lo, hi = r["ci95"]
        sp = r["speed_m_s"]
        print(
            f"{k:7s} {r['samples']:8d} {r['minutes']:8.1f}  {r['success']:2d}/{r['episodes']:<2d} "
            f"[{lo:.2f}, {hi:.2f}]        {np.nan if sp is None else sp:7.3f}  {r['falls']}"
        )


if __name__ == "__main__":
    main()
