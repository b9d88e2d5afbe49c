"""``export_policy``: write one format to a temporary file, check parity, move it into place and
write the sidecar."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from melacli.checkpoint import atomic_write_json, prepare_output_dir, write_failed
from melacli.errors import MelaError
from melacli.export.formats import (
    FORMATS,
    PARITY_MIN_OBS,
    PARITY_TOL,
    SUFFIX,
    Progress,
    sidecar_path,
)
from melacli.export.npz import _write_npz
from melacli.export.onnx import _write_onnx
from melacli.export.parity import _parity_message, check_parity
from melacli.export.sidecar import sidecar
from melacli.export.source import (
    DeterministicPolicy,
    SourcePolicy,
    load_source,
    rollout_observations,
)
from melacli.export.torchscript import _write_torchscript


def default_out(src: SourcePolicy, fmt: str) -> Path:
    """``<run>/export/policy<suffix>`` beside the policy file."""
    return src.policy_file.parent / "export" / f"{src.policy_file.stem}{SUFFIX[fmt]}"


def export_policy(
    run_or_policy: str | Path | SourcePolicy,
    fmt: str,
    out: str | Path | None = None,
    with_gate: bool = False,
    obs: np.ndarray | None = None,
    n_obs: int = PARITY_MIN_OBS,
    seed: int = 0,
    tol: float = PARITY_TOL,
    progress: Progress | None = None,
) -> list[Path]:
    """Export the deterministic policy; returns ``[file, sidecar JSON]``.

    The file is written to a temporary name in the destination folder, checked against the
    torch policy (:func:`check_parity`) and only then moved into place; a miss raises a
    MelaError and leaves nothing behind. ``obs`` overrides the rollout observations.
    """
    if fmt not in FORMATS:
        raise MelaError(f"--format: '{fmt}' unknown; choose one of {', '.join(FORMATS)}")
    src = load_source(run_or_policy)
    if with_gate and not src.gated:
        raise MelaError("--with-gate: needs a gated policy (mela or moe); this one is an expert")
    dest = Path(out) if out is not None else default_out(src, fmt)
    if dest.is_dir():
        raise MelaError(f"--out: {dest} is a folder; give the file to write (e.g. {dest}/policy)")
    prepare_output_dir(dest.parent, "--out")
    if obs is None:
        obs = rollout_observations(src, n_obs, seed, progress=progress)
    module = DeterministicPolicy(src.actor, with_gate=with_gate).eval()
    tmp = dest.with_name(f".{dest.name}.tmp{os.getpid()}")
    try:
        if progress is not None:
            progress(f"writing {fmt}", 0, 1)
        if fmt == "onnx":
            _write_onnx(module, tmp)
        elif fmt == "torchscript":
            _write_torchscript(module, tmp)
        else:
            amap = src.action_map
            _write_npz(src.actor, tmp, amap.low, amap.high)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise write_failed(dest, e) from None
    try:
        res = check_parity(tmp, src, obs=obs, n_obs=len(obs), tol=tol, fmt=fmt)
        if not res.ok:
            raise MelaError(_parity_message(dest, res))
        os.replace(tmp, dest)
    finally:
        tmp.unlink(missing_ok=True)
    side = sidecar_path(dest)
    atomic_write_json(side, sidecar(src, fmt, dest, with_gate, res))
    if progress is not None:
        progress(f"writing {fmt}", 1, 1)
    return [dest, side]
