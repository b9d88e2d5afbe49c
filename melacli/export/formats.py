"""The export formats, their file suffixes, versions and tolerances, and the sidecar's name."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

FORMATS = ("onnx", "torchscript", "npz")
SUFFIX = {"onnx": ".onnx", "torchscript": ".jit.pt", "npz": ".npz"}
EXPORT_FORMAT = "mela-export"
EXPORT_VERSION = 1
PARITY_TOL = 1e-5
"""Largest allowed |exported - torch| on actions and gate weights."""
PARITY_MIN_OBS = 1000
ONNX_OPSET = 17

Progress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``."""


def sidecar_path(path: Path) -> Path:
    return Path(path).with_name(Path(path).name + ".json")
