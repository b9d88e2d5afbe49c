"""The CPU bf16 fast path of a ReLU MLP's forward without gradients: oneDNN linear with fused ReLU.

Under CPU bf16 autocast an ``nn.Linear`` + ``relu`` layer is a cast of the input, of the weight
and of the bias, an ``addmm`` and a separate ReLU pass (bf16 elementwise work runs at about half
fp32's speed on this CPU). :func:`fused_mlp` calls oneDNN's linear with the bias and the ReLU
fused in (``torch.ops.mkldnn._linear_pointwise``) instead. The SAC update runs two such
forwards without gradients each step (the policy and the target critics on the next
observations); measured at batch 512 on one thread, the policy's forward takes ~160 us fused
against ~320 us under autocast.

It gives *the same numbers* as autocast (bf16 inputs, weights and biases, fp32 accumulation,
bf16 outputs); the tests check this bit for bit. :meth:`melacli.nets.mlp.MLP.forward` uses it
whenever gradients are off, bf16 autocast is on for a CPU input and oneDNN is available;
:func:`set_enabled` switches it off (benchmarks, tests). With gradients on, the plain autocast
path runs: a hand-written backward measured slower than autograd's (Python per layer).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence

import torch

_ENABLED = True
_BF16 = torch.bfloat16


def _have_onednn() -> bool:
    """oneDNN with its fused linear and native bf16 kernels (AVX-512 BF16 or AMX): without
    them ``_linear_pointwise`` refuses bf16 inputs ("could not create a primitive
    descriptor", seen on an AVX2-only CPU)."""
    try:
        return (
            torch.backends.mkldnn.is_available()
            and hasattr(torch.ops.mkldnn, "_linear_pointwise")
            and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        )
    except (AttributeError, RuntimeError):
        return False


_AVAILABLE = _have_onednn()


def set_enabled(enabled: bool) -> bool:
    """Switch the fast path on or off for the whole process; returns the previous setting."""
    global _ENABLED
    previous, _ENABLED = _ENABLED, bool(enabled)
    return previous


@contextlib.contextmanager
def enabled(on: bool) -> Iterator[None]:
    """``with enabled(False): ...`` runs the block with the plain autocast path."""
    previous = set_enabled(on)
    try:
        yield
    finally:
        set_enabled(previous)


def applies(x: torch.Tensor) -> bool:
    """Whether :func:`fused_mlp` runs for input ``x``: a CPU tensor under bf16 autocast with
    gradients off (``torch.no_grad``)."""
    return (
        _ENABLED
        and not torch.is_grad_enabled()
        and _AVAILABLE
        and x.device.type == "cpu"
        and torch.is_autocast_enabled("cpu")
        and torch.get_autocast_dtype("cpu") == _BF16
    )


def fused_mlp(x: torch.Tensor, layers: Sequence[torch.nn.Linear]) -> torch.Tensor:
    """Run ``layers`` (ReLU between them, none after the last) on ``x`` (B, in) in bf16 with
    oneDNN's fused linear+ReLU; no autograd graph. Returns (B, out) bf16, bit for bit what
    bf16 autocast's ``linear`` / ``relu`` sequence gives."""
    return fused_linears(x, [(layer.weight, layer.bias) for layer in layers])


def fused_linears(
    x: torch.Tensor, layers: Sequence[tuple[torch.Tensor, torch.Tensor]]
) -> torch.Tensor:
    """:func:`fused_mlp` for layers given as ``(weight (out, in), bias (out,))`` pairs."""
    with torch.autocast("cpu", enabled=False):
        h = x.to(_BF16)
        last = len(layers) - 1
        for i, (weight, bias) in enumerate(layers):
            h = torch.ops.mkldnn._linear_pointwise(
                h, weight.to(_BF16), bias.to(_BF16), "relu" if i < last else "none", [], ""
            )
    return h
