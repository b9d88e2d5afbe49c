"""The update machinery under :class:`~melacli.train.sac.SAC`: the torch device, the CPU
allocator setting, and a direct fused-Adam step and gradient clearing without the optimiser's
Python overhead."""

from __future__ import annotations

import ctypes

import torch

from melacli.errors import MelaError


def resolve_device(name: str) -> torch.device:
    """``cpu`` or ``cuda[:N]``; a CUDA request without CUDA raises :class:`MelaError`."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise MelaError(f"sac.device: '{name}' is not a torch device; use cpu or cuda") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise MelaError(
            f"sac.device: '{name}' requested but CUDA is not available in this torch build "
            f'({torch.__version__}); use --set sac.device="cpu"'
        )
    if device.type not in ("cpu", "cuda"):
        raise MelaError(f"sac.device: '{name}' is not supported; use cpu or cuda")
    return device


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 matrix products natively: on the CPU the AVX-512 BF16 or
    AMX instructions (``torch.cpu._is_avx512_bf16_supported``, ``_is_amx_tile_supported``), on
    CUDA ``torch.cuda.is_bf16_supported``. Without them bf16 is emulated and slower than fp32,
    so ``sac.autocast_bf16`` falls back to fp32 there: a 512 x 256 x 256 linear forward and
    backward under bf16 autocast took 60 ms against 1.8 ms in fp32 on an AVX2-only CPU, and a
    two-layer 256-wide MLP at batch 512 took 35 ms against 11 ms on an AVX-512 Xeon without
    BF16 (one thread each). oneDNN's own check (``torch.ops.mkldnn._is_mkldnn_bf16_supported``)
    says yes on any AVX-512 CPU, so it only serves where torch lacks the instruction probes."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    probes = [
        getattr(torch.cpu, name, None)
        for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    ]
    try:
        if all(callable(probe) for probe in probes):
            return any(bool(probe()) for probe in probes)  # type: ignore[misc]
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


_ALLOCATOR_TUNED = False


def tune_cpu_allocator() -> bool:
    """Keep freed activation buffers in the process heap instead of returning them to the OS.

    glibc serves blocks over 128 KiB with mmap and unmaps them on free, so every large
    activation of a big-batch update page-faults afresh (measured here: elementwise ops 2-20x
    slower, with large run-to-run noise, inside a VM). Raising the mmap and trim thresholds to
    32 MiB / 1 GiB keeps those pages mapped. Process-wide, idempotent; a no-op off glibc.
    Returns whether the thresholds were set.
    """
    global _ALLOCATOR_TUNED
    if _ALLOCATOR_TUNED:
        return True
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_top_pad, m_mmap_threshold = -1, -2, -3
        ok = libc.mallopt(m_mmap_threshold, 32 << 20) == 1
        ok = ok and libc.mallopt(m_trim_threshold, 1 << 30) == 1
        ok = ok and libc.mallopt(m_top_pad, 64 << 20) == 1
    except (OSError, AttributeError):
        return False
    _ALLOCATOR_TUNED = ok
    return ok


def adam_step(opt: torch.optim.Optimizer) -> None:
    """``opt.step()`` for a one-group fused Adam, calling the fused kernel directly.

    ``Optimizer.step`` spends ~0.17 ms of Python per call here (hooks, profiler label, grouping
    tensors by device and dtype) around a ~0.1 ms kernel; an update makes three steps. This does
    what ``torch.optim.adam._fused_adam`` does for one device and dtype (add 1 to the step
    counters, then ``torch._fused_adam_``) on the optimiser's own state, so the numbers and
    ``state_dict()`` are the same. Anything else (first step, a missing gradient, amsgrad,
    several groups, not fused) goes through ``opt.step()``. The lists of state tensors are kept
    on the optimiser between calls while its ``state`` is the same object (``load_state_dict``
    replaces it).
    """
    groups = opt.param_groups
    group = groups[0]
    params: list[torch.Tensor] = group["params"]
    cache = getattr(opt, "_mela_adam_cache", None)
    if cache is None or cache[0] is not opt.state or cache[1] is not params:
        cache = None
        if (
            len(groups) == 1
            and isinstance(opt, torch.optim.Adam)
            and group.get("fused")
            and not group.get("amsgrad")
            and not group.get("decoupled_weight_decay")
            and len(opt.state) == len(params)
        ):
            states = [opt.state[p] for p in params]
            cache = (
                opt.state,
                params,
                [st["exp_avg"] for st in states],
                [st["exp_avg_sq"] for st in states],
                [st["step"] for st in states],
            )
            opt._mela_adam_cache = cache  # type: ignore[attr-defined]
    grads = [p.grad for p in params]
    if cache is None or any(g is None for g in grads):
        opt.step()
        return
    _, _, exp_avgs, exp_avg_sqs, steps = cache
    beta1, beta2 = group["betas"]
    torch._foreach_add_(steps, 1)
    torch._fused_adam_(
        params,
        grads,  # type: ignore[arg-type]
        exp_avgs,
        exp_avg_sqs,
        [],
        steps,
        amsgrad=False,
        lr=group["lr"],
        beta1=beta1,
        beta2=beta2,
        weight_decay=group["weight_decay"],
        eps=group["eps"],
        maximize=group["maximize"],
        grad_scale=None,
        found_inf=None,
    )


def clear_grads(params: list[torch.Tensor]) -> None:
    """``zero_grad(set_to_none=True)`` without the optimiser's hooks and profiler label."""
    for p in params:
        p.grad = None
