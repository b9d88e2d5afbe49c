"""The ``torchscript`` format (``torch.jit.trace`` of the deterministic wrapper)."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import torch

from melacli.export.source import DeterministicPolicy


def _write_torchscript(module: DeterministicPolicy, path: Path) -> None:
    example = torch.zeros(4, 25)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer notes on shape-derived constants
        traced = torch.jit.trace(module, (example,), check_trace=False)
    buf = io.BytesIO()  # serialised here, written by Python: a failed write is an OSError
    torch.jit.save(traced, buf)
    Path(path).write_bytes(buf.getvalue())
