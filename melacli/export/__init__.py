"""``mela export``: the deterministic policy as one self-contained file for deployment.

Formats (``FORMATS``):

- ``onnx``: input ``obs`` (B, 25) float32 with a dynamic batch axis; output ``action`` (B, 12) =
  tanh(mean) in [-1, 1] and, with ``with_gate``, ``gate`` (B, N). For MELA the graph holds the
  gate and all N experts and synthesises the network per step (eq. 4-5). Written with torch's
  TorchScript-based exporter (``dynamo=False``): the dynamo exporter needs ``onnxscript``, which
  is not a mela dependency.
- ``torchscript``: ``torch.jit.trace`` of the same wrapper (``torch.jit.script`` is deprecated);
  load with ``torch.jit.load``; returns ``action`` or ``(action, gate)``.
- ``npz``: the raw weights of every expert and of the gate for a C/C++ controller; the sidecar
  JSON states the equations, and :func:`numpy_forward` is a pure-numpy reference of them.

Every export is written beside a sidecar JSON (``<file>.json``) naming the observation layout,
action bounds and scaling, the filter and rates, the mela version, the source run and the
parity result. Before a file is moved into place it is checked: its outputs (onnxruntime, the
loaded TorchScript, or the numpy reference) must match the torch policy within ``PARITY_TOL`` on
at least ``PARITY_MIN_OBS`` observations from real rollouts; a miss fails the export.
:func:`check_parity` runs the same check on an existing file (e.g. one that was tampered with).

Modules: :mod:`~melacli.export.formats` (format table, tolerances, sidecar name),
:mod:`~melacli.export.source` (the torch source, its deterministic wrapper, rollout
observations), one module per format (:mod:`~melacli.export.onnx`,
:mod:`~melacli.export.torchscript`, :mod:`~melacli.export.npz`), :mod:`~melacli.export.load`
(exported files as numpy policies), :mod:`~melacli.export.parity` (the parity check),
:mod:`~melacli.export.sidecar` (the sidecar JSON) and :mod:`~melacli.export.writer`
(:func:`export_policy`). This package re-exports the names its callers use.

May import :mod:`melacli.checkpoint`, :mod:`melacli.env`, :mod:`melacli.nets` (through the
checkpoint), :mod:`melacli.errors`; never :mod:`melacli.train`, :mod:`melacli.eval` or the CLI.
"""

from __future__ import annotations

from melacli.export.formats import FORMATS, PARITY_MIN_OBS, PARITY_TOL, SUFFIX, sidecar_path
from melacli.export.load import ExportedPolicy, detect_format, load_exported
from melacli.export.npz import npz_arrays, npz_equations, numpy_forward
from melacli.export.parity import ParityResult, check_parity, verify_export
from melacli.export.sidecar import sidecar
from melacli.export.source import (
    DeterministicPolicy,
    SourcePolicy,
    load_source,
    rollout_observations,
    single_thread,
    torch_reference,
)
from melacli.export.writer import default_out, export_policy

__all__ = [
    "FORMATS",
    "PARITY_MIN_OBS",
    "PARITY_TOL",
    "SUFFIX",
    "DeterministicPolicy",
    "ExportedPolicy",
    "ParityResult",
    "SourcePolicy",
    "check_parity",
    "default_out",
    "detect_format",
    "export_policy",
    "load_exported",
    "load_source",
    "npz_arrays",
    "npz_equations",
    "numpy_forward",
    "rollout_observations",
    "sidecar",
    "sidecar_path",
    "single_thread",
    "torch_reference",
    "verify_export",
]
