"""Run folders, atomic files, checkpoints and self-describing policy files.

A run folder holds::

    config.json        the resolved configuration (rebuilds the run)
    meta.json          kind (pretrain | cotrain), stage, mela version, observation layout,
                       action bounds, actor spec, start time
    metrics.csv        one row per log interval (samples, losses, reward terms, eval)
    checkpoint.pt      everything to resume exactly (learner, replay, env states, RNGs)
    policy.pt          the deterministic policy: actor spec + weights + meta (loadable alone)
    learning_curve.png

Every write goes to a temporary file in the same folder and is moved into place with
``os.replace``, so an interrupted write never leaves a half file behind.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from melacli import __version__
from melacli.env import layout, robot
from melacli.errors import MelaError

POLICY_FORMAT = "mela-policy"
CHECKPOINT_FORMAT = "mela-checkpoint"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def atomic_torch_save(path: Path, obj: Any) -> None:
    """``torch.save`` straight into a temporary file beside ``path``, then ``os.replace``
    (no in-memory copy of a large checkpoint)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def describe_interface(env_cfg: dict[str, Any]) -> dict[str, Any]:
    """Observation layout, action bounds, filter and rates: what a controller needs."""
    from melacli.env.control import ActionMap

    amap = ActionMap.from_config(env_cfg.get("action", {"mapping": "joint-range"}))
    return {
        "observation": {
            "dim": layout.OBS_DIM,
            "fields": {k: [s.start, s.stop] for k, s in layout.FIELDS.items()},
            "names": layout.field_names(),
            "expert_input": [layout.EXPERT_SLICE.start, layout.EXPERT_SLICE.stop],
            "gate_input": layout.GATE_INDEX.tolist(),
        },
        "action": {
            "dim": layout.ACT_DIM,
            "joints": list(robot.JOINT_NAMES),
            "low_rad": amap.low.tolist(),
            "high_rad": amap.high.tolist(),
            "mapping": "q_ref = low + (a + 1) / 2 * (high - low), a = tanh(mean) in [-1, 1]",
            "kind": amap.mapping,
        },
        "control": {
            "policy_hz": env_cfg.get("policy_hz"),
            "physics_dt_s": env_cfg.get("physics_dt"),
            "filter": {
                "type": "butterworth",
                "order": 1,
                "cutoff_hz": env_cfg.get("filter_cutoff_hz"),
                "enabled": env_cfg.get("filter_enabled"),
            },
            "speed_limit_rad_s": env_cfg.get("speed_limit"),
            "pd": {"kp": robot.KP, "kd": robot.KD},
        },
    }


def make_meta(kind: str, stage: str, config: dict[str, Any], actor_spec: dict[str, Any]) -> dict:
    return {
        "kind": kind,
        "stage": stage,
        "task": config["env"]["task"],
        "mela_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "actor": actor_spec,
        **describe_interface(config["env"]),
    }


def save_policy(path: Path, actor: torch.nn.Module, meta: dict[str, Any], config: dict) -> None:
    """Write a self-contained policy file (weights + spec + meta + config)."""
    state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    atomic_torch_save(
        path,
        {
            "format": POLICY_FORMAT,
            "version": 1,
            "actor_spec": actor.spec,
            "state_dict": state,
            "meta": json.loads(json.dumps(meta, default=_json_default)),
            "config": json.loads(json.dumps(config, default=_json_default)),
        },
    )


def _torch_load(path: Path, weights_only: bool) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=weights_only)
    except FileNotFoundError:
        raise MelaError(f"{path}: not found") from None
    except Exception as e:  # corrupted, truncated or not a torch file
        raise MelaError(
            f"{path}: cannot be read as a mela file ({type(e).__name__}); "
            "it may be corrupted or truncated"
        ) from None


def resolve_policy_file(path: str | Path) -> Path:
    """A run folder -> its policy.pt; a file -> itself; the name of a shipped policy
    (``fall-recovery``, ``trotting``; :mod:`melacli.policies`) -> its checked package file, unless
    a folder or file of that name exists. Clear errors when missing."""
    from melacli import policies

    p = Path(path)
    if policies.is_shipped_name(path) and not p.exists():
        return policies.shipped_path(str(path))
    if p.is_dir():
        f = p / "policy.pt"
        if not f.exists():
            raise MelaError(
                f"{p}: no policy.pt in this run folder (is it a mela run that has finished or "
                "been interrupted? interrupted runs save one too)"
            )
        return f
    if not p.exists():
        raise MelaError(f"{p}: no such run folder or policy file")
    return p


def load_policy(path: str | Path, expect_arch: str | None = None) -> tuple[torch.nn.Module, dict]:
    """Rebuild an actor from a run folder or a policy file; returns (actor in eval mode, file)."""
    from melacli.nets import build_actor

    f = resolve_policy_file(path)
    blob = _torch_load(f, weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        kind = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise MelaError(f"{f}: is not a mela policy file (found {kind!r})")
    spec = dict(blob["actor_spec"])
    if expect_arch is not None and spec["arch"] != expect_arch:
        raise MelaError(f"{f}: holds a '{spec['arch']}' policy, expected '{expect_arch}'")
    actor = build_actor(**spec)
    actor.load_state_dict(blob["state_dict"])
    actor.eval()
    return actor, blob


def load_checkpoint(run: Path) -> dict[str, Any]:
    """The full training state of a run folder (for ``--resume``)."""
    f = Path(run) / "checkpoint.pt"
    if not Path(run).is_dir():
        raise MelaError(f"--resume: {run} is not a run folder")
    if not f.exists():
        raise MelaError(f"--resume: {run} has no checkpoint.pt to resume from")
    try:
        blob = _torch_load(f, weights_only=False)
    except MelaError as e:
        raise MelaError(f"--resume: {e}") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        kind = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise MelaError(f"--resume: {f}: is not a mela checkpoint (found {kind!r})")
    return blob


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise MelaError(f"{path}: not found") from None
    except json.JSONDecodeError as e:
        raise MelaError(f"{path}: invalid JSON ({e.msg} at line {e.lineno})") from None


def new_run_dir(root: Path, stage: str) -> Path:
    """``root/<stage>-YYYYmmdd-HHMMSS`` (suffixed if taken)."""
    base = Path(root) / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}"
    p, k = base, 1
    while p.exists():
        p = Path(f"{base}-{k}")
        k += 1
    p.mkdir(parents=True)
    return p
