"""Run folders made by hand for tests that need a policy but not a training run."""

from __future__ import annotations

from pathlib import Path

from melacli.checkpoint import atomic_write_json, save_policy
from melacli.interface import make_meta
from melacli.nets import build_actor
from melacli.train.runconfig import load_run_config

TINY_NETS = ["sac.actor_hidden=[16,16]", "sac.gate_hidden=[8,8]"]


def make_run(root: Path, arch: str, stage: str, seed: int = 0, init: dict | None = None) -> Path:
    """A run folder like a real one (config.json, meta.json, policy.pt) with a random actor
    (16x16 experts, 8x8 gate, 4 experts for gated architectures)."""
    cfg = load_run_config(stage, "paper", TINY_NETS).model_dump(mode="json")
    actor = build_actor(arch, n_experts=4, expert_hidden=(16, 16), gate_hidden=(8, 8), seed=seed)
    meta = make_meta("cotrain" if stage == "cotrain" else "pretrain", stage, cfg, actor.spec)
    if init:
        meta["init"] = init
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_json(root / "config.json", cfg)
    atomic_write_json(root / "meta.json", meta)
    save_policy(root / "policy.pt", actor, meta, cfg)
    return root
