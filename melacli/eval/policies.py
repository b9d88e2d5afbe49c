"""What ``mela eval --policy`` accepts: torch run folders and policy files, exported files, the
baseline; each as a numpy policy that masks what its training task did not observe."""

from __future__ import annotations

import glob
import math
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from melacli.env import layout
from melacli.env.tasks import observed_fields
from melacli.errors import MelaError


class PolicyFn(Protocol):
    """What the runner drives: ``reset(env)`` at each episode start, then ``act`` each step."""

    name: str
    n_experts: int  # 0 for policies without a gate

    def reset(self, env: Any) -> None: ...

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """obs (25,) float32, the full observation -> action (12,) in [-1, 1], gate (N,)|None."""
        ...


class TorchPolicy:
    """A trained actor (run folder or policy.pt): deterministic action ``tanh(mean)``."""

    def __init__(self, path: str | Path) -> None:
        import torch

        from melacli.checkpoint import load_policy
        from melacli.interface import (
            policy_action_map,
            policy_goal_obs_max,
            policy_lin_vel_frame,
            policy_trot_goal,
        )

        self._torch = torch
        self.actor, blob = load_policy(path)
        meta = blob.get("meta", {}) or {}
        self.task = str(meta.get("task", "target-following"))
        self.trot_goal_m = policy_trot_goal(blob)  # its goal ahead (the env adopts it)
        self.mask = layout.mask_for(observed_fields(self.task, self.trot_goal_m))
        self.arch = str(blob["actor_spec"]["arch"])
        self.n_experts = int(getattr(self.actor, "n_experts", 1)) if self.arch != "expert" else 0
        self.name = str(path)
        self.action_map = policy_action_map(blob)  # what its actions mean (the env adopts it)
        self.lin_vel_frame = policy_lin_vel_frame(blob)  # what it observed (the env adopts it)
        self.goal_obs_max_m = policy_goal_obs_max(blob)  # how far it sees its goal (adopted)
        self.expert: int | None = None  # a gated policy's expert alone (:meth:`only_expert`)
        self._solo: Any = None
        self._gate: Any = None  # a gated policy's weights held fixed (:meth:`fixed_gate`)

    def only_expert(self, expert: int) -> TorchPolicy:
        """Act with expert ``expert`` alone, the gate held at one-hot ``expert``; returns self."""
        if self.n_experts == 0:
            raise MelaError(f"--policy: '{self.name}' has no experts to pick {EXPERT_SEP}{expert}")
        if not 0 <= expert < self.n_experts:
            raise MelaError(
                f"--policy: {EXPERT_SEP}{expert} out of range; '{self.name}' has experts "
                f"0..{self.n_experts - 1}"
            )
        self._solo = self.actor.experts.expert(expert).eval()
        self.expert = expert
        self.name = f"{self.name}{EXPERT_SEP}{expert}"
        return self

    def fixed_gate(self, weights: Sequence[float]) -> TorchPolicy:
        """Act with the gate held at ``weights`` (N values >= 0, normalised to sum 1) in every
        state: the MELA blend (or MoE mixture) of those weights; returns self."""
        w = [float(v) for v in weights]
        if self.n_experts == 0:
            raise MelaError(f"--policy: '{self.name}' has no gate to hold at {GATE_SEP}...")
        if len(w) != self.n_experts:
            raise MelaError(
                f"--policy: {GATE_SEP} got {len(w)} weights; '{self.name}' has "
                f"{self.n_experts} experts (give one weight each, comma-separated)"
            )
        if any(not math.isfinite(v) or v < 0 for v in w) or sum(w) <= 0:
            raise MelaError(f"--policy: {GATE_SEP} weights {w} must be finite, >= 0 and not all 0")
        total = sum(w)
        self._gate = self._torch.tensor([v / total for v in w], dtype=self._torch.float32)
        self.name = f"{self.name}{GATE_SEP}{','.join(f'{v:g}' for v in w)}"
        return self

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        torch = self._torch
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, np.float32) * self.mask).unsqueeze(0)
            if self._solo is not None:
                mean, _ = self.actor.split_output(self._solo(self.actor.expert_in(x)))
                gate = np.eye(self.n_experts)[self.expert]
            elif self._gate is not None:
                mean, _, _ = self.actor.blend(x, self._gate[None])
                gate = self._gate.double().numpy()
            else:
                mean, _, g = self.actor(x)
                gate = g[0].double().numpy() if g is not None else None
            a = torch.tanh(mean)[0].double().numpy()
        return a, gate

    def describe(self) -> dict[str, Any]:
        out = {"kind": "torch", "arch": self.arch, "task": self.task, "n_experts": self.n_experts}
        if self._gate is not None:
            out["fixed_gate"] = [float(v) for v in self._gate]
        return out if self.expert is None else out | {"expert": self.expert}


class ExportedPolicy:
    """An exported policy. Contract of the hook ``melacli.export.load_exported(path)``: it
    returns ``(fn, meta)`` with ``fn(obs (B, 25) float32) -> (action (B, 12) in [-1, 1],
    gate (B, N) or None)`` and ``meta`` a dict with at least ``task``."""

    def __init__(self, path: Path) -> None:
        try:
            from melacli import export  # type: ignore[attr-defined]
        except ImportError:
            export = None
        if export is None or not hasattr(export, "load_exported"):
            raise MelaError(
                f"--policy: {path}: exported policies need melacli.export (load_exported); "
                "give a run folder, a policy.pt or baseline instead"
            )

        self.fn, meta = export.load_exported(path)
        self.task = str((meta or {}).get("task", "target-following"))
        from melacli.interface import (
            policy_action_map,
            policy_goal_obs_max,
            policy_lin_vel_frame,
            policy_trot_goal,
        )

        blob = {"meta": meta or {}}  # the sidecar holds what a policy file's meta does
        self.trot_goal_m = policy_trot_goal(blob)
        self.mask = layout.mask_for(observed_fields(self.task, self.trot_goal_m))
        n = int((meta or {}).get("n_experts", 0) or 0)
        self.n_experts = n if n > 1 else 0
        self.name = str(path)
        self.action_map = policy_action_map(blob)
        self.lin_vel_frame = policy_lin_vel_frame(blob)
        self.goal_obs_max_m = policy_goal_obs_max(blob)

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        a, g = self.fn((np.asarray(obs, np.float32) * self.mask)[None])
        return np.asarray(a, np.float64)[0], (None if g is None else np.asarray(g)[0])

    def describe(self) -> dict[str, Any]:
        return {"kind": "exported", "task": self.task, "n_experts": self.n_experts}


POLICY_HELP = (
    "a run folder, a policy.pt, an exported .onnx/.npz/.jit.pt file, baseline, or a shipped "
    "policy (fall-recovery, trotting); a gated one's expert K alone as POLICY#expert=K, or "
    "its gate held at given weights as POLICY#gate=W0,W1,..."
)

EXPERT_SEP = "#expert="
"""``POLICY#expert=K``: expert K of a gated policy alone, its gate held at one-hot K."""
GATE_SEP = "#gate="
"""``POLICY#gate=W0,...``: a gated policy with its gate held at these weights everywhere."""


def _torch_base(base: str, sep: str) -> TorchPolicy:
    """The gated torch policy ``base`` that ``sep`` (a separator) applies to."""
    pol = load_any_policy(base)
    if not isinstance(pol, TorchPolicy):
        raise MelaError(f"--policy: '{base}': {sep} needs a run folder, a policy.pt or a name")
    return pol


def load_any_policy(spec: str | Path) -> PolicyFn:
    """``baseline`` | run folder | ``.pt`` file | ``.onnx``/``.npz`` export -> a policy
    (``#expert=K`` / ``#gate=W0,...`` after a gated torch policy: see the separators)."""
    if EXPERT_SEP in str(spec):
        base, _, k = str(spec).rpartition(EXPERT_SEP)
        if not k.isdigit():
            raise MelaError(f"--policy: '{spec}': give {EXPERT_SEP}K with K an expert index")
        return _torch_base(base, EXPERT_SEP).only_expert(int(k))
    if GATE_SEP in str(spec):
        base, _, ws = str(spec).rpartition(GATE_SEP)
        try:
            weights = [float(v) for v in ws.split(",")]
        except ValueError:
            raise MelaError(
                f"--policy: '{spec}': give {GATE_SEP}W0,W1,... with one number per expert"
            ) from None
        return _torch_base(base, GATE_SEP).fixed_gate(weights)
    if str(spec) == "baseline":
        from melacli.eval.baseline import BaselineController

        return BaselineController()
    p = Path(spec)
    from melacli import policies

    if policies.is_shipped_name(spec) and not p.exists():
        return TorchPolicy(spec)  # a shipped policy, checked against its record
    if not p.exists():
        raise MelaError(f"--policy: '{spec}' not found; give {POLICY_HELP}")
    if p.name.endswith(".jit.pt") or p.suffix in (".onnx", ".npz"):  # melacli.export files
        return ExportedPolicy(p)
    if p.is_dir() or p.suffix == ".pt":
        return TorchPolicy(p)
    raise MelaError(f"--policy: '{spec}' has an unknown type '{p.suffix}'; give {POLICY_HELP}")


def _natural_key(path: str) -> list[Any]:
    """Sort key that orders digit runs by value: ``policy-25000`` before ``policy-100000``."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path)]


def expand_policy_specs(specs: Sequence[str]) -> list[str]:
    """The ``--policy`` values with each glob pattern (``*``, ``?``, ``[``) replaced by the
    paths it matches in natural order, e.g. a run's ``snapshots/*.pt`` from the first
    snapshot to the last; other values are kept as given. A pattern that matches nothing is
    an error."""
    out: list[str] = []
    for spec in specs:
        if not glob.has_magic(spec) or Path(spec).exists():
            out.append(spec)
            continue
        found = sorted(glob.glob(spec), key=_natural_key)
        if not found:
            raise MelaError(f"--policy: the pattern '{spec}' matches no file; give {POLICY_HELP}")
        out += found
    return out


def describe_policy(pol: PolicyFn) -> dict[str, Any]:
    if hasattr(pol, "describe"):
        return {"spec": pol.name, **pol.describe()}
    return {"spec": pol.name, "kind": "baseline", "n_experts": 0}
