"""Learner throughput: sample-updates per second of one full SAC update.

One update = critic step + actor step (with the smoothing loss) + temperature step + soft target
update, on a synthetic batch already in memory (replay sampling and environment excluded).
Cases, measured round-robin in the same process so they share the machine's state:

- ``expert-baseline``: the stage-1 expert, eager fp32, batch 256, plain (for-loop) Adam;
- ``expert-fast``: the same networks with mela's fast settings (bf16 autocast, large batch,
  fused Adam);
- ``mela-fast`` / ``moe-fast``: the 8-expert MELA / MoE actor (paper sizes), same settings.

``ratio`` is sample-updates/s relative to the baseline; ``cost_vs_expert`` is the per-sample
cost relative to ``expert-fast``. Medians over ``repeats`` rounds.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from melacli.env import layout
from melacli.nets import build_actor
from melacli.train.optim import resolve_device
from melacli.train.sac import SAC, SACConfig

FAST_BATCH = 4096
"""Batch of the fast configuration (bf16 GEMMs on AMX reach their speed from about 2k rows)."""


@dataclass(frozen=True)
class LearnerCase:
    """One configuration to time."""

    name: str
    arch: str
    batch: int
    bf16: bool
    fused_adam: bool


def default_cases(fast_batch: int = FAST_BATCH) -> list[LearnerCase]:
    """Baseline, fast expert, fast MELA and fast MoE."""
    return [
        LearnerCase("expert-baseline", "expert", 256, False, False),
        LearnerCase("expert-fast", "expert", fast_batch, True, True),
        LearnerCase("mela-fast", "mela", fast_batch, True, True),
        LearnerCase("moe-fast", "moe", fast_batch, True, True),
    ]


def _synthetic_batch(b: int, device: torch.device) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    batch = {
        "obs": torch.randn(b, layout.OBS_DIM, generator=g),
        "action": torch.rand(b, layout.ACT_DIM, generator=g) * 2 - 1,
        "reward": torch.rand(b, generator=g),
        "next_obs": torch.randn(b, layout.OBS_DIM, generator=g),
        "done": (torch.rand(b, generator=g) < 0.01).float(),
    }
    return {k: v.to(device) for k, v in batch.items()}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_updates(sac: SAC, batch: dict[str, torch.Tensor], seconds: float) -> float:
    """Updates per second over at least ``seconds`` (and at least 3 updates)."""
    n, start = 0, time.perf_counter()
    while True:
        sac.update(batch)
        n += 1
        _sync(sac.device)
        elapsed = time.perf_counter() - start
        if n >= 3 and elapsed >= seconds:
            return n / elapsed


def bench_learner(
    repeats: int = 3,
    seconds: float = 2.0,
    device: str = "cpu",
    experts: int = 8,
    fast_batch: int = FAST_BATCH,
    threads: int | None = None,
    cases: list[LearnerCase] | None = None,
    progress: Callable[[str], None] | None = None,
) -> list[dict[str, Any]]:
    """Time each case ``repeats`` times (round-robin), ``seconds`` each; return one row per case.

    Row keys: name, arch, batch, dtype, experts, updates_per_s, sample_updates_per_s (medians),
    ratio (vs ``expert-baseline``), cost_vs_expert (per-sample cost vs ``expert-fast``), runs
    (every repeat's sample-updates/s). ``threads`` defaults to min(2, cores) on CPU.
    """
    dev = resolve_device(device)
    if dev.type == "cpu":
        torch.set_num_threads(threads or min(2, os.cpu_count() or 1))
    cases = cases or default_cases(fast_batch)
    sacs: dict[str, SAC] = {}
    batches: dict[str, dict[str, torch.Tensor]] = {}
    for case in cases:
        cfg = SACConfig(
            batch_size=case.batch,
            autocast_bf16=case.bf16,
            fused_adam=case.fused_adam,
            device=str(dev),
        )
        actor = build_actor(case.arch, n_experts=experts, seed=0)
        sacs[case.name] = SAC(cfg, actor, seed=0)
        batches[case.name] = _synthetic_batch(case.batch, dev)
        for _ in range(3):  # warm-up: allocator, oneDNN primitive caches
            sacs[case.name].update(batches[case.name])
    runs: dict[str, list[float]] = {c.name: [] for c in cases}
    for r in range(repeats):
        for case in cases:
            ups = _time_updates(sacs[case.name], batches[case.name], seconds)
            runs[case.name].append(ups)
            if progress is not None:
                progress(f"round {r + 1}/{repeats} {case.name}: {ups * case.batch:,.0f} samples/s")
    rows: list[dict[str, Any]] = []
    for case in cases:
        ups = statistics.median(runs[case.name])
        rows.append(
            {
                "name": case.name,
                "arch": case.arch,
                "batch": case.batch,
                "dtype": "bf16 autocast" if case.bf16 else "fp32",
                "experts": experts if case.arch != "expert" else 1,
                "updates_per_s": ups,
                "sample_updates_per_s": ups * case.batch,
                "runs": [u * case.batch for u in runs[case.name]],
            }
        )
    by_name = {row["name"]: row for row in rows}
    base = by_name.get("expert-baseline")
    fast = by_name.get("expert-fast")
    for row in rows:
        sps = row["sample_updates_per_s"]
        row["ratio"] = sps / base["sample_updates_per_s"] if base else None
        row["cost_vs_expert"] = fast["sample_updates_per_s"] / sps if fast else None
    return rows
