"""The ``npz`` format: raw weights for a C/C++ controller, their equations and a pure-numpy
reference forward pass."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from melacli.env import robot


def npz_arrays(
    actor: nn.Module, action_low: np.ndarray | None = None, action_high: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The raw weights as arrays (row-vector convention: ``h @ W + b``, W is (in, out)).

    ``expert_W{i}`` (N, in_i, out_i), ``expert_b{i}`` (N, out_i) for every layer (N = 1 for a
    single expert); ``gate_W{i}`` (in_i, out_i), ``gate_b{i}`` (out_i,) for a gated policy;
    ``expert_input_index`` and ``gate_input_index`` pick the networks' inputs from the
    observation; ``action_low`` / ``action_high`` (12,) in rad: the policy's action bounds
    (given; by default the robot's joint-range bounds).
    """
    spec = actor.spec
    arrs: dict[str, np.ndarray] = {
        "arch": np.array(spec["arch"]),
        "act_dim": np.array(int(spec["act_dim"])),
        "expert_input_index": np.array(spec["expert_index"], np.int64),
        "action_low": np.asarray(
            robot.ACTION_LOW if action_low is None else action_low, np.float64
        ),
        "action_high": np.asarray(
            robot.ACTION_HIGH if action_high is None else action_high, np.float64
        ),
    }
    with torch.no_grad():
        if spec["arch"] == "expert":
            layers = [m for m in actor.net.layers]
            for i, lin in enumerate(layers):
                arrs[f"expert_W{i}"] = lin.weight.T.unsqueeze(0).numpy().copy()
                arrs[f"expert_b{i}"] = lin.bias.unsqueeze(0).numpy().copy()
            arrs["n_experts"] = np.array(1)
        else:
            bank = actor.experts
            for i in range(bank.n_layers):
                arrs[f"expert_W{i}"] = bank.weights[i].numpy().copy()
                arrs[f"expert_b{i}"] = bank.biases[i].numpy().copy()
            for i, lin in enumerate(actor.gate.net.layers):
                arrs[f"gate_W{i}"] = lin.weight.T.numpy().copy()
                arrs[f"gate_b{i}"] = lin.bias.numpy().copy()
            arrs["gate_input_index"] = np.array(spec["gate_index"], np.int64)
            arrs["n_experts"] = np.array(int(spec["n_experts"]))
    return arrs


def _n_layers(arrs: Any, prefix: str) -> int:
    n = 0
    while f"{prefix}_W{n}" in arrs:
        n += 1
    return n


def numpy_forward(
    arrs: Any, obs: np.ndarray, chunk: int = 64
) -> tuple[np.ndarray, np.ndarray | None]:
    """The npz equations in pure numpy (float64), as a C/C++ controller would run them.

    ``obs (B, 25) -> (action (B, act_dim) in [-1, 1], gate (B, N) or None)``. MELA builds the
    synthesised weights literally per sample (eq. 4-5), ``chunk`` samples at a time.
    """
    x = np.atleast_2d(np.asarray(obs, np.float64))
    arch = str(arrs["arch"])
    act_dim = int(arrs["act_dim"])
    h = x[:, np.asarray(arrs["expert_input_index"])]
    ne = _n_layers(arrs, "expert")
    W = [np.asarray(arrs[f"expert_W{i}"], np.float64) for i in range(ne)]
    b = [np.asarray(arrs[f"expert_b{i}"], np.float64) for i in range(ne)]
    gate = None
    if arch == "expert":
        for i in range(ne):
            h = h @ W[i][0] + b[i][0]
            if i < ne - 1:
                h = np.maximum(h, 0.0)
    else:
        g = x[:, np.asarray(arrs["gate_input_index"])]
        ng = _n_layers(arrs, "gate")
        for i in range(ng):
            g = g @ np.asarray(arrs[f"gate_W{i}"], np.float64) + np.asarray(arrs[f"gate_b{i}"])
            if i < ng - 1:
                g = np.maximum(g, 0.0)
        g = np.exp(g - g.max(axis=1, keepdims=True))
        gate = g / g.sum(axis=1, keepdims=True)
        outs = []
        for s in range(0, len(h), chunk):
            hc, a = h[s : s + chunk], gate[s : s + chunk]
            for i in range(ne):
                if arch == "mela":  # eq. 4-5: W_i = sum_n a_n W_i^n, B_i = sum_n a_n B_i^n
                    wi = np.einsum("bn,nio->bio", a, W[i])
                    hc = np.einsum("bi,bio->bo", hc, wi) + a @ b[i]
                else:  # moe: each expert's layer on its own stream, outputs blended at the end
                    hc = (hc[None] if i == 0 else hc) @ W[i] + b[i][:, None, :]  # (N, B, out)
                if i < ne - 1:
                    hc = np.maximum(hc, 0.0)
            if arch == "moe":
                hc = np.einsum("bn,nbo->bo", a, hc)
            outs.append(hc)
        h = np.concatenate(outs) if outs else np.zeros((0, 2 * act_dim))
    return np.tanh(h[:, :act_dim]), gate


def npz_equations(arch: str) -> dict[str, str]:
    """The equations of the npz file (row-vector convention, ``W`` stored as (in, out))."""
    eq = {
        "convention": "row vectors: a layer is h @ W + b with W of shape (in, out); in column "
        "form that is W^T h + b. relu(x) = max(x, 0). Layers i = 0..L-1, relu after all but "
        "the last.",
        "inputs": "x_e = obs[expert_input_index], x_g = obs[gate_input_index] (the paper: 23 "
        "and 11 values; observation.expert_input / gate_input list them)",
        "output": "a = tanh(first act_dim (12) entries of the last layer); the other 12 are the "
        "raw log-std of the stochastic policy and are not needed",
        "joint_reference": "q_ref = action_low + (a + 1) / 2 * (action_high - action_low) (rad), "
        "then the first-order Butterworth low-pass at control.filter.cutoff_hz",
    }
    if arch == "expert":
        eq["network"] = "h_0 = x_e; h_{i+1} = relu(h_i @ expert_W{i}[0] + expert_b{i}[0])"
    else:
        eq["gate"] = (
            "alpha = softmax(relu(relu(x_g @ gate_W0 + gate_b0) @ gate_W1 + gate_b1) @ gate_W2 "
            "+ gate_b2), alpha in [0, 1]^N, sum 1 (for other depths: same pattern)"
        )
    if arch == "mela":
        eq["synthesis"] = (
            "eq. 4: W_i = sum_n alpha_n expert_W{i}[n], B_i = sum_n alpha_n expert_b{i}[n]; "
            "eq. 5: y = tanh(relu(relu(x_e @ W_0 + B_0) @ W_1 + B_1) @ W_2 + B_2) applied to "
            "the first act_dim entries"
        )
    elif arch == "moe":
        eq["synthesis"] = (
            "note S3: o_n = relu(relu(x_e @ expert_W0[n] + expert_b0[n]) @ expert_W1[n] + "
            "expert_b1[n]) @ expert_W2[n] + expert_b2[n]; o = sum_n alpha_n o_n; "
            "a = tanh(o[:act_dim])"
        )
    return eq


def _write_npz(
    actor: nn.Module, path: Path, action_low: np.ndarray, action_high: np.ndarray
) -> None:
    with open(path, "wb") as f:
        np.savez(f, **npz_arrays(actor, action_low, action_high))
