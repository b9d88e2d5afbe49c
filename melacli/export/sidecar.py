"""The sidecar JSON written beside every export (interface, equations, source run, parity)."""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from melacli import __version__
from melacli.export.formats import EXPORT_FORMAT, EXPORT_VERSION, ONNX_OPSET
from melacli.export.npz import npz_equations
from melacli.export.parity import ParityResult
from melacli.export.source import SourcePolicy
from melacli.interface import describe_interface
from melacli.policies import file_sha256


def sidecar(
    src: SourcePolicy, fmt: str, dest: Path, with_gate: bool, parity: ParityResult
) -> dict[str, Any]:
    """The JSON beside an export: interface, equations (npz), source run and parity."""
    meta = src.blob.get("meta", {})
    iface = {k: meta[k] for k in ("observation", "action", "control") if k in meta}
    if len(iface) < 3:
        iface = describe_interface(src.env_config, src.actor.spec)
    spec = src.actor.spec
    outputs = {"action": "(B, 12) tanh(mean) in [-1, 1]"}
    if with_gate or (fmt == "npz" and src.gated):
        outputs["gate"] = f"(B, {spec.get('n_experts')}) gate weights (softmax)"
    doc: dict[str, Any] = {
        "format": fmt,
        "export_format": EXPORT_FORMAT,
        "export_version": EXPORT_VERSION,
        "file": dest.name,
        "sha256": file_sha256(dest),
        "mela_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "task": src.task,
        "arch": spec["arch"],
        "n_experts": int(spec.get("n_experts", 1)),
        "with_gate": bool(with_gate),
        "actor": spec,
        "inputs": {
            "obs": "(B, 25) float32, layout in observation; a goal (x, y) farther than "
            "observation.goal_obs_max_m (when > 0) scaled to that length, its direction kept"
        },
        "outputs": outputs,
        **iface,
        "source": {
            "policy_file": str(src.policy_file.resolve()),
            "run": str(src.policy_file.parent.resolve()),
            "task": src.task,
            "stage": meta.get("stage"),
            "kind": meta.get("kind"),
            "policy_mela_version": meta.get("mela_version"),
        },
        "parity": asdict(parity),
    }
    if fmt == "onnx":
        doc["onnx"] = {"opset": ONNX_OPSET, "exporter": "torch.onnx (dynamo=False)"}
    if fmt == "npz":
        n_expert_in = len(spec.get("expert_index", range(23)))
        doc["equations"] = npz_equations(spec["arch"])
        doc["arrays"] = {
            "expert_W{i}": "(N, in_i, out_i) float32, N = 1 for a single expert",
            "expert_b{i}": "(N, out_i) float32",
            "gate_W{i}": "(in_i, out_i) float32 (gated policies)",
            "gate_b{i}": "(out_i,) float32",
            "expert_input_index": f"({n_expert_in},) int64 indices into obs",
            "gate_input_index": f"({len(spec.get('gate_index', []))},) int64 indices into obs "
            "(gated policies)",
            "action_low": "(12,) rad",
            "action_high": "(12,) rad",
            "arch": "expert | mela | moe",
            "act_dim": "12",
            "n_experts": "N",
        }
    return json.loads(json.dumps(doc, default=str))
