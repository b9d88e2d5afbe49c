"""The ``torchscript`` format (``torch.jit.trace`` of the deterministic wrapper)."""

from __future__ import annotations

import warnings
from pathlib import Path

import torch

from melacli.export.source import DeterministicPolicy


def _write_torchscript(module: DeterministicPolicy, path: Path) -> None:
    example = torch.zeros(4, 25)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer notes on shape-derived constants
        traced = torch.jit.trace(module, (example,), check_trace=False)
    traced.save(str(path))
