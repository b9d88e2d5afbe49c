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
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import warnings
import zipfile
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from melacli import __version__
from melacli.checkpoint import (
    atomic_write_json,
    describe_interface,
    load_policy,
    read_json,
    resolve_policy_file,
)
from melacli.env import robot
from melacli.errors import MelaError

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


# ------------------------------------------------------------------------------------- source
@dataclass
class SourcePolicy:
    """A torch policy and what describes it: the policy file's blob and its path."""

    actor: nn.Module
    blob: dict[str, Any]
    policy_file: Path

    @property
    def arch(self) -> str:
        return str(self.actor.spec["arch"])

    @property
    def gated(self) -> bool:
        return self.arch != "expert"

    @property
    def task(self) -> str:
        meta, cfg = self.blob.get("meta", {}), self.blob.get("config", {})
        return str(meta.get("task") or cfg.get("env", {}).get("task") or "target-following")

    @property
    def env_config(self) -> dict[str, Any]:
        return dict(self.blob.get("config", {}).get("env", {}))


def load_source(run_or_policy: str | Path | SourcePolicy) -> SourcePolicy:
    """A run folder or ``policy.pt`` -> :class:`SourcePolicy` (actor in eval mode, on CPU)."""
    if isinstance(run_or_policy, SourcePolicy):
        return run_or_policy
    f = resolve_policy_file(run_or_policy)
    actor, blob = load_policy(f)
    return SourcePolicy(actor.cpu().eval(), blob, f)


class DeterministicPolicy(nn.Module):
    """``obs (B, 25) -> action = tanh(mean) (B, 12)`` and, with ``with_gate``, ``gate (B, N)``."""

    def __init__(self, actor: nn.Module, with_gate: bool = False) -> None:
        super().__init__()
        self.actor = actor
        self.with_gate = with_gate

    def forward(self, obs: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        out = self.actor(obs)
        action = torch.tanh(out.mean)
        if self.with_gate:
            return action, out.gate
        return action


@torch.no_grad()
def torch_reference(actor: nn.Module, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Eager torch float32: ``obs (B, 25) -> (action (B, 12), gate (B, N) or None)``."""
    out = actor(torch.as_tensor(np.asarray(obs, np.float32)))
    gate = None if out.gate is None else out.gate.numpy()
    return torch.tanh(out.mean).numpy(), gate


# --------------------------------------------------------------------------- parity rollouts
@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one intra-op thread inside the block (restored after).

    Per-step batch-1 forwards are far slower with several threads on a loaded machine (measured
    on the shared 2-core box: 83 ms vs 0.7 ms for a paper-size MELA actor).
    """
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def rollout_observations(
    source: SourcePolicy,
    n: int = PARITY_MIN_OBS,
    seed: int = 0,
    random_frac: float = 0.3,
    episode_s: float = 4.0,
    progress: Progress | None = None,
) -> np.ndarray:
    """(n, 25) float32 observations from seeded episodes of the policy in its task env.

    Each step takes a uniform random action with probability ``random_frac`` (else the policy's
    deterministic action), so short episodes still cover many states; episodes last
    ``episode_s`` seconds and are reset with seeds ``seed, seed + 1, ...``.
    """
    from melacli.env.locomotion import LocomotionEnv

    env_cfg = source.env_config | {"episode_s": episode_s}
    env = LocomotionEnv(source.task, env_cfg)
    rng = np.random.default_rng(seed)
    out = np.empty((n, env.observation_space.shape[0]), np.float32)
    try:
        with single_thread():
            _fill(env, source, out, seed, rng, random_frac, progress)
    finally:
        env.close()
    if progress is not None:
        progress("parity rollouts", n, n)
    return out


def _fill(
    env: Any,
    source: SourcePolicy,
    out: np.ndarray,
    seed: int,
    rng: np.random.Generator,
    random_frac: float,
    progress: Progress | None,
) -> None:
    """Write observations into ``out`` (n, 25) episode after episode."""
    n = len(out)
    k, ep = 0, 0
    while k < n:
        obs, _ = env.reset(seed=seed + ep)
        ep += 1
        while k < n:
            out[k] = obs
            k += 1
            if rng.random() < random_frac:
                act = rng.uniform(-1.0, 1.0, robot.ACTION_LOW.shape)
            else:
                act = torch_reference(source.actor, obs[None])[0][0].astype(np.float64)
            obs, _, term, trunc, info = env.step(act)
            if progress is not None and k % 100 == 0:
                progress("parity rollouts", k, n)
            if term or trunc or info.get("diverged"):
                break


# ----------------------------------------------------------------------------------- npz
def npz_arrays(actor: nn.Module) -> dict[str, np.ndarray]:
    """The raw weights as arrays (row-vector convention: ``h @ W + b``, W is (in, out)).

    ``expert_W{i}`` (N, in_i, out_i), ``expert_b{i}`` (N, out_i) for every layer (N = 1 for a
    single expert); ``gate_W{i}`` (in_i, out_i), ``gate_b{i}`` (out_i,) for a gated policy;
    ``expert_input_index`` and ``gate_input_index`` pick the networks' inputs from the
    observation; ``action_low`` / ``action_high`` (12,) in rad.
    """
    spec = actor.spec
    arrs: dict[str, np.ndarray] = {
        "arch": np.array(spec["arch"]),
        "act_dim": np.array(int(spec["act_dim"])),
        "expert_input_index": np.array(spec["expert_index"], np.int64),
        "action_low": robot.ACTION_LOW.astype(np.float64),
        "action_high": robot.ACTION_HIGH.astype(np.float64),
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
        "inputs": "x_e = obs[expert_input_index] (23 values), x_g = obs[gate_input_index] "
        "(11 values)",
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


# ------------------------------------------------------------------------------ writers
def _write_onnx(module: DeterministicPolicy, path: Path) -> None:
    example = torch.zeros(4, 25)
    outs = ["action", "gate"] if module.with_gate else ["action"]
    axes = {name: {0: "batch"} for name in ["obs", *outs]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # legacy-exporter deprecation and tracer notes
        torch.onnx.export(
            module,
            (example,),
            str(path),
            input_names=["obs"],
            output_names=outs,
            dynamic_axes=axes,
            opset_version=ONNX_OPSET,
            dynamo=False,
        )


def _write_torchscript(module: DeterministicPolicy, path: Path) -> None:
    example = torch.zeros(4, 25)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # tracer notes on shape-derived constants
        traced = torch.jit.trace(module, (example,), check_trace=False)
    traced.save(str(path))


def _write_npz(actor: nn.Module, path: Path) -> None:
    with open(path, "wb") as f:
        np.savez(f, **npz_arrays(actor))


# ------------------------------------------------------------------------------- loading
class ExportedPolicy:
    """An exported policy loaded for inference (``mela eval`` calls this through
    :func:`load_exported`).

    ``policy(obs)`` maps (25,) -> (12,) or (B, 25) -> (B, 12) actions in [-1, 1] (float64);
    ``policy.act_and_gate(obs)`` also returns the gate weights (B, N) where the file has them
    (npz always for gated policies; onnx/torchscript when exported ``with_gate``), else None.
    It also unpacks as ``fn, meta = policy`` (``fn = act_and_gate``, ``meta = info``).
    """

    def __init__(self, path: Path, fmt: str, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.fmt = fmt
        self.meta = meta
        self.has_gate = False
        self.n_experts = int(meta.get("n_experts", 1) or 1)
        self.task = str(meta.get("task") or meta.get("source", {}).get("task") or "")
        self._run: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray | None]]
        if fmt == "onnx":
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
            names = [o.name for o in sess.get_outputs()]
            self.has_gate = "gate" in names

            def run(x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
                res = sess.run(None, {"obs": x.astype(np.float32)})
                return res[0], (res[names.index("gate")] if self.has_gate else None)

            self._run = run
        elif fmt == "torchscript":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load notice
                mod = torch.jit.load(str(path), map_location="cpu").eval()

            @torch.no_grad()
            def run(x: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
                out = mod(torch.as_tensor(x, dtype=torch.float32))
                if isinstance(out, tuple):
                    self.has_gate = True
                    return out[0].numpy(), out[1].numpy()
                return out.numpy(), None

            self.has_gate = bool(meta.get("with_gate", False))
            self._run = run
        elif fmt == "npz":
            with np.load(path, allow_pickle=False) as z:
                arrs = {k: z[k] for k in z.files}
            self.has_gate = str(arrs["arch"]) != "expert"
            self.n_experts = int(arrs["n_experts"])
            self._run = lambda x: numpy_forward(arrs, x)
        elif fmt == "torch":
            actor, blob = load_policy(path)
            self.task = str(SourcePolicy(actor, blob, path).task)
            self.has_gate = str(actor.spec["arch"]) != "expert"
            self.n_experts = int(actor.spec.get("n_experts", 1))
            self._run = lambda x: torch_reference(actor, x)
        else:
            raise MelaError(f"{path}: unknown export format '{fmt}'; one of {', '.join(FORMATS)}")

    def act_and_gate(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """(B, 25) -> (actions (B, 12), gate (B, N) or None); a (25,) input gives (12,), (N,)."""
        x = np.asarray(obs, np.float32)
        single = x.ndim == 1
        a, g = self._run(np.atleast_2d(x))
        a = np.asarray(a, np.float64)
        g = None if g is None else np.asarray(g, np.float64)
        if single:
            return a[0], (None if g is None else g[0])
        return a, g

    def gate(self, obs: np.ndarray) -> np.ndarray | None:
        return self.act_and_gate(obs)[1]

    @property
    def info(self) -> dict[str, Any]:
        """The sidecar JSON plus ``task``, ``n_experts``, ``format`` (always present)."""
        return self.meta | {"task": self.task, "n_experts": self.n_experts, "format": self.fmt}

    def __iter__(self) -> Iterator[Any]:
        """``fn, meta = load_exported(path)`` (the ``melacli.eval.runner`` hook): ``fn`` is
        :meth:`act_and_gate`, ``meta`` is :attr:`info`."""
        return iter((self.act_and_gate, self.info))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act_and_gate(obs)[0]


def sidecar_path(path: Path) -> Path:
    return Path(path).with_name(Path(path).name + ".json")


def detect_format(path: Path) -> str:
    """The format of ``path``: from its sidecar JSON, else from the suffix and contents."""
    side = sidecar_path(path)
    if side.exists():
        fmt = read_json(side).get("format")
        if fmt in FORMATS:
            return str(fmt)
    name = path.name.lower()
    if name.endswith(".onnx"):
        return "onnx"
    if name.endswith(".npz"):
        return "npz"
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
        if any("/code/" in n or n.endswith("constants.pkl") for n in names):
            return "torchscript"
        return "torch"
    raise MelaError(f"{path}: not an exported mela policy (.onnx, .jit.pt, .npz) nor a policy.pt")


def load_exported(path: str | Path, fmt: str | None = None) -> ExportedPolicy:
    """Load an exported file (or a run folder / ``policy.pt``) as a numpy policy.

    Returns an :class:`ExportedPolicy`: callable ``(25,) or (B, 25) -> actions`` in [-1, 1];
    ``.act_and_gate`` / ``.gate`` give the gate weights where available.
    """
    p = Path(path)
    if p.is_dir():
        p = resolve_policy_file(p)
    if not p.exists():
        raise MelaError(f"{p}: no such exported policy")
    fmt = fmt or detect_format(p)
    side = sidecar_path(p)
    meta = read_json(side) if side.exists() and fmt != "torch" else {}
    try:
        return ExportedPolicy(p, fmt, meta)
    except MelaError:
        raise
    except Exception as e:  # corrupt or foreign file
        raise MelaError(f"{p}: cannot be loaded as a {fmt} policy ({type(e).__name__}: {e})") from e


# ------------------------------------------------------------------------------- parity
@dataclass
class ParityResult:
    """Largest absolute differences between an exported file and the torch policy."""

    max_abs_error: float
    gate_max_abs_error: float | None
    n_observations: int
    tolerance: float
    ok: bool
    reference: str = "torch eager float32"


def check_parity(
    path: str | Path,
    source: str | Path | SourcePolicy | None = None,
    obs: np.ndarray | None = None,
    n_obs: int = PARITY_MIN_OBS,
    seed: int = 0,
    tol: float = PARITY_TOL,
    fmt: str | None = None,
    progress: Progress | None = None,
) -> ParityResult:
    """Compare an exported file with the torch policy on rollout observations.

    ``source`` defaults to the policy file named in the sidecar JSON; ``obs`` (B, 25) defaults
    to :func:`rollout_observations` of ``n_obs`` steps. ``ok`` is False when any action or gate
    weight differs by more than ``tol`` (or is not finite).
    """
    p = Path(path)
    if source is None:
        side = sidecar_path(p)
        if not side.exists():
            raise MelaError(f"{p}: no sidecar {side.name}; pass the source policy explicitly")
        source = read_json(side).get("source", {}).get("policy_file")
        if not source:
            raise MelaError(f"{side}: names no source.policy_file")
    src = load_source(source)
    if obs is None:
        obs = rollout_observations(src, n_obs, seed, progress=progress)
    exp = load_exported(p, fmt)
    ref_a, ref_g = torch_reference(src.actor, obs)
    a, g = exp.act_and_gate(obs)
    err = float(np.max(np.abs(a - ref_a))) if len(obs) else 0.0
    if not np.isfinite(a).all() or a.shape != ref_a.shape:
        err = float("inf")
    gerr = None
    if g is not None and ref_g is not None:
        gerr = float(np.max(np.abs(g - ref_g))) if g.shape == ref_g.shape else float("inf")
        if not np.isfinite(g).all():
            gerr = float("inf")
    ok = err <= tol and (gerr is None or gerr <= tol)
    return ParityResult(err, gerr, int(len(obs)), tol, bool(ok))


def verify_export(path: str | Path, **kwargs: Any) -> ParityResult:
    """:func:`check_parity` that raises a MelaError when the file misses the tolerance."""
    res = check_parity(path, **kwargs)
    if not res.ok:
        raise MelaError(_parity_message(Path(path), res))
    return res


def _parity_message(path: Path, r: ParityResult) -> str:
    g = "" if r.gate_max_abs_error is None else f", gate {r.gate_max_abs_error:.3g}"
    return (
        f"{path}: parity check failed: max |exported - torch| action {r.max_abs_error:.3g}{g} "
        f"on {r.n_observations} observations (tolerance {r.tolerance:g})"
    )


# ------------------------------------------------------------------------------- export
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    dest.parent.mkdir(parents=True, exist_ok=True)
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
            _write_npz(src.actor, tmp)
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


def sidecar(
    src: SourcePolicy, fmt: str, dest: Path, with_gate: bool, parity: ParityResult
) -> dict[str, Any]:
    """The JSON beside an export: interface, equations (npz), source run and parity."""
    meta = src.blob.get("meta", {})
    iface = {k: meta[k] for k in ("observation", "action", "control") if k in meta}
    if len(iface) < 3:
        iface = describe_interface(src.env_config)
    spec = src.actor.spec
    outputs = {"action": "(B, 12) tanh(mean) in [-1, 1]"}
    if with_gate or (fmt == "npz" and src.gated):
        outputs["gate"] = f"(B, {spec.get('n_experts')}) gate weights (softmax)"
    doc: dict[str, Any] = {
        "format": fmt,
        "export_format": EXPORT_FORMAT,
        "export_version": EXPORT_VERSION,
        "file": dest.name,
        "sha256": _sha256(dest),
        "mela_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "task": src.task,
        "arch": spec["arch"],
        "n_experts": int(spec.get("n_experts", 1)),
        "with_gate": bool(with_gate),
        "actor": spec,
        "inputs": {"obs": "(B, 25) float32, layout in observation"},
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
        doc["equations"] = npz_equations(spec["arch"])
        doc["arrays"] = {
            "expert_W{i}": "(N, in_i, out_i) float32, N = 1 for a single expert",
            "expert_b{i}": "(N, out_i) float32",
            "gate_W{i}": "(in_i, out_i) float32 (gated policies)",
            "gate_b{i}": "(out_i,) float32",
            "expert_input_index": "(23,) int64 indices into obs",
            "gate_input_index": "(11,) int64 indices into obs (gated policies)",
            "action_low": "(12,) rad",
            "action_high": "(12,) rad",
            "arch": "expert | mela | moe",
            "act_dim": "12",
            "n_experts": "N",
        }
    return json.loads(json.dumps(doc, default=str))
