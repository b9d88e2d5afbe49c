"""The ``onnx`` format (torch's TorchScript-based exporter, ``dynamo=False``)."""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import torch

from melacli.export.formats import ONNX_OPSET
from melacli.export.source import DeterministicPolicy


def _write_onnx(module: DeterministicPolicy, path: Path) -> None:
    example = torch.zeros(4, 25)
    outs = ["action", "gate"] if module.with_gate else ["action"]
    axes = {name: {0: "batch"} for name in ["obs", *outs]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # legacy-exporter deprecation and tracer notes
        buf = io.BytesIO()  # serialised here, written by Python: a failed write is an OSError
        torch.onnx.export(
            module,
            (example,),
            buf,
            input_names=["obs"],
            output_names=outs,
            dynamic_axes=axes,
            opset_version=ONNX_OPSET,
            dynamo=False,
        )
    Path(path).write_bytes(buf.getvalue())
