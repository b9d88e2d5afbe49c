"""Loading an exported file (or a policy.pt) as a numpy policy: :func:`load_exported`."""

from __future__ import annotations

import warnings
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch

from melacli.checkpoint import load_policy, read_json, resolve_policy_file
from melacli.errors import MelaError
from melacli.export.formats import FORMATS, sidecar_path
from melacli.export.npz import numpy_forward
from melacli.export.source import SourcePolicy, torch_reference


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
        a = np.clip(np.asarray(a, np.float64), -1.0, 1.0)  # exports made before the clamp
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
        """``fn, meta = load_exported(path)`` (the ``melacli.eval.policies`` hook): ``fn`` is
        :meth:`act_and_gate`, ``meta`` is :attr:`info`."""
        return iter((self.act_and_gate, self.info))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act_and_gate(obs)[0]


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
    if meta.get("sha256"):
        from melacli.policies import file_sha256

        if file_sha256(p) != meta["sha256"]:
            raise MelaError(
                f"{p}: does not match the sha256 in {side.name}; the file changed or is damaged "
                "since it was exported (export it again)"
            )
    try:
        return ExportedPolicy(p, fmt, meta)
    except MelaError:
        raise
    except Exception as e:  # corrupt or foreign file
        raise MelaError(f"{p}: cannot be loaded as a {fmt} policy ({type(e).__name__}: {e})") from e
