"""The parity check: an exported file against the torch policy on rollout observations."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from melacli.checkpoint import read_json
from melacli.errors import MelaError
from melacli.export.formats import PARITY_MIN_OBS, PARITY_TOL, Progress, sidecar_path
from melacli.export.load import load_exported
from melacli.export.source import SourcePolicy, load_source, rollout_observations, torch_reference


@dataclass
class ParityResult:
    """Largest absolute differences between an exported file and the torch policy."""

    max_abs_error: float
    gate_max_abs_error: float | None
    n_observations: int
    tolerance: float
    ok: bool
    reference: str = "torch eager float32"


def check_parity(
    path: str | Path,
    source: str | Path | SourcePolicy | None = None,
    obs: np.ndarray | None = None,
    n_obs: int = PARITY_MIN_OBS,
    seed: int = 0,
    tol: float = PARITY_TOL,
    fmt: str | None = None,
    progress: Progress | None = None,
) -> ParityResult:
    """Compare an exported file with the torch policy on rollout observations.

    ``source`` defaults to the policy file named in the sidecar JSON; ``obs`` (B, 25) defaults
    to :func:`rollout_observations` of ``n_obs`` steps. ``ok`` is False when any action or gate
    weight differs by more than ``tol`` (or is not finite).
    """
    p = Path(path)
    if source is None:
        side = sidecar_path(p)
        if not side.exists():
            raise MelaError(f"{p}: no sidecar {side.name}; pass the source policy explicitly")
        source = read_json(side).get("source", {}).get("policy_file")
        if not source:
            raise MelaError(f"{side}: names no source.policy_file")
    src = load_source(source)
    if obs is None:
        obs = rollout_observations(src, n_obs, seed, progress=progress)
    exp = load_exported(p, fmt)
    ref_a, ref_g = torch_reference(src.actor, obs)
    a, g = exp.act_and_gate(obs)
    err = float(np.max(np.abs(a - ref_a))) if len(obs) else 0.0
    if not np.isfinite(a).all() or a.shape != ref_a.shape:
        err = float("inf")
    gerr = None
    if g is not None and ref_g is not None:
        gerr = float(np.max(np.abs(g - ref_g))) if g.shape == ref_g.shape else float("inf")
        if not np.isfinite(g).all():
            gerr = float("inf")
    ok = err <= tol and (gerr is None or gerr <= tol)
    return ParityResult(err, gerr, int(len(obs)), tol, bool(ok))


def verify_export(path: str | Path, **kwargs: Any) -> ParityResult:
    """:func:`check_parity` that raises a MelaError when the file misses the tolerance."""
    res = check_parity(path, **kwargs)
    if not res.ok:
        raise MelaError(_parity_message(Path(path), res))
    return res


def _parity_message(path: Path, r: ParityResult) -> str:
    g = "" if r.gate_max_abs_error is None else f", gate {r.gate_max_abs_error:.3g}"
    return (
        f"{path}: parity check failed: max |exported - torch| action {r.max_abs_error:.3g}{g} "
        f"on {r.n_observations} observations (tolerance {r.tolerance:g})"
    )
