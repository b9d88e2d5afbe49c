"""Run folders, atomic files, checkpoints and self-describing policy files (their interface
record and its readers: :mod:`melacli.interface`).

A run folder holds::

    config.json        the resolved configuration (rebuilds the run)
    meta.json          kind (pretrain | cotrain), stage, mela version, observation layout,
                       action bounds, actor spec, start time
    metrics.csv        one row per log interval (samples, losses, reward terms, eval)
    checkpoint.pt      everything to resume exactly (learner, replay, env states, RNGs)
    policy.pt          the deterministic policy: actor spec + weights + meta (loadable alone)
    learning_curve.png

Every write goes to a temporary file in the same folder and is moved into place with
``os.replace``, so an interrupted write never leaves a half file behind.
"""

from __future__ import annotations

import fcntl
import json
import os
import pickle
import re
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from melacli.errors import MelaError

POLICY_FORMAT = "mela-policy"
CHECKPOINT_FORMAT = "mela-checkpoint"


def write_failed(path: Path, e: OSError) -> MelaError:
    """The one-line error of a write that failed (full disk, file-size limit, permissions):
    exit code 1, the previous file (if any) untouched."""
    why = e.strerror or type(e).__name__
    return MelaError(
        f"{path}: cannot write ({why}); free disk space, raise the file-size limit or fix the "
        "folder's permissions (the previous file, if any, is unchanged)",
        exit_code=1,
    )


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``; a failed write
    raises :func:`write_failed` and leaves neither a temporary file nor a changed ``path``."""
    path = Path(path)
    tmp = _tmp_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        raise write_failed(path, e) from None
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, default=_json_default) + "\n").encode())


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def atomic_torch_save(path: Path, obj: Any) -> None:
    """``torch.save`` straight into a temporary file beside ``path``, then ``os.replace``
    (no in-memory copy of a large checkpoint). A failed write raises :func:`write_failed`."""
    path = Path(path)
    tmp = _tmp_path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        raise write_failed(path, e) from None
    except RuntimeError as e:  # torch's zip writer reports the file's OSError as a RuntimeError
        cause = e.__context__
        if isinstance(cause, OSError):
            raise write_failed(path, cause) from None
        if "write" not in str(e).lower():
            raise
        raise write_failed(path, OSError(0, "write failed")) from None
    finally:
        tmp.unlink(missing_ok=True)


_TMP_NAME = re.compile(r"\..+\.tmp(\d+)")


def remove_stale_tmp(folder: Path, any_pid: bool = False) -> list[Path]:
    """Remove the temporary files (``.NAME.tmpPID``) that a killed writer left in ``folder``:
    those of processes no longer running, or all of them with ``any_pid`` (the caller holds
    the folder's :class:`RunLock`, so no other writer is at work). Returns what was removed."""
    removed = []
    for p in Path(folder).glob(".*.tmp*"):
        m = _TMP_NAME.fullmatch(p.name)
        if m is None or not p.is_file():
            continue
        pid = int(m.group(1))
        if any_pid or (pid != os.getpid() and not _pid_alive(pid)):
            p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError):
        return True
    return True


def prepare_output_dir(folder: Path, what: str) -> Path:
    """Make ``folder`` (with parents) and check that files can be written in it, before any
    work whose results would go there; a one-line MelaError naming ``what`` (e.g. ``--out``)
    otherwise. Removes temporary files that killed writers left there."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise MelaError(f"{what}: {folder} is a file; give a folder")
    probe = folder / f".probe.tmp{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
    except OSError as e:
        raise MelaError(f"{what}: cannot write in {folder} ({e.strerror})") from None
    finally:
        probe.unlink(missing_ok=True)
    remove_stale_tmp(folder)
    return folder


class RunLock:
    """An exclusive ``flock`` on ``RUN/.lock`` held while a process trains in ``RUN``: a second
    ``pretrain --out RUN`` or a ``--resume RUN`` of a run still training gets a one-line error.
    The kernel releases it when the holder exits, however it exits (kill -9 included)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / ".lock"
        self._f: Any = None

    def acquire(self, what: str) -> RunLock:
        """Take the lock (raises MelaError naming ``what``, e.g. ``--out``, when it is held)
        and remove the temporary files that killed writers left behind."""
        try:
            f = open(self.path, "a+")  # noqa: SIM115 - held until release()
        except OSError as e:
            raise MelaError(
                f"{what}: {self.run_dir}: cannot use this folder ({e.strerror})"
            ) from None
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            pid = f.read().strip() or "?"
            f.close()
            raise MelaError(
                f"{what}: {self.run_dir} is in use by another mela process (pid {pid}); wait for "
                "it to finish or stop it (Ctrl-C saves a checkpoint), then try again"
            ) from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._f = f
        remove_stale_tmp(self.run_dir, any_pid=True)
        return self

    def release(self) -> None:
        if self._f is not None:
            fcntl.flock(self._f, fcntl.LOCK_UN)
            self._f.close()
            self._f = None


def save_policy(path: Path, actor: torch.nn.Module, meta: dict[str, Any], config: dict) -> None:
    """Write a self-contained policy file (weights + spec + meta + config)."""
    state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
    atomic_torch_save(
        path,
        {
            "format": POLICY_FORMAT,
            "version": 1,
            "actor_spec": actor.spec,
            "state_dict": state,
            "meta": json.loads(json.dumps(meta, default=_json_default)),
            "config": json.loads(json.dumps(config, default=_json_default)),
        },
    )


def _numpy_safe_globals() -> list[Any]:
    """The numpy pieces a checkpoint's arrays pickle to (array, dtype and dtype classes): plain
    data, allow-listed for ``torch.load(weights_only=True)``."""
    try:
        from numpy._core.multiarray import _reconstruct  # numpy >= 2
    except ImportError:  # pragma: no cover - numpy 1.x
        from numpy.core.multiarray import _reconstruct

    dtypes = {type(np.dtype(c)) for c in "?bBhHiIlLqQefdFD"}
    return [_reconstruct, np.ndarray, np.dtype, *dtypes]


def _torch_load(path: Path) -> Any:
    """The one loader of every mela ``.pt`` file (policy, checkpoint): checks the zip records'
    CRC32 (a flipped byte fails here), then ``torch.load(weights_only=True)`` with only numpy's
    plain-data types allowed, so a file can never run code. Errors are one-line MelaErrors."""
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
    except FileNotFoundError:
        raise MelaError(f"{path}: not found") from None
    except IsADirectoryError:
        raise MelaError(f"{path}: is a folder, not a mela file") from None
    except OSError as e:
        raise MelaError(f"{path}: cannot read ({e.strerror})") from None
    except (zipfile.BadZipFile, EOFError, ValueError):
        bad = "(archive)"
    if bad is not None:
        raise MelaError(
            f"{path}: is damaged ({bad} fails its checksum) or not a mela file; it may be "
            "corrupted or truncated"
        )
    try:
        with torch.serialization.safe_globals(_numpy_safe_globals()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        lines = [ln.strip() for ln in str(e).splitlines()]
        why = next((ln for ln in lines if "GLOBAL" in ln or "but got" in ln), "unsupported object")
        raise MelaError(
            f"{path}: holds objects a mela file never does, refused without running them "
            f"({why[:160]}); do not load files of unknown origin"
        ) from None
    except Exception as e:  # corrupted, truncated or not a torch file
        raise MelaError(
            f"{path}: cannot be read as a mela file ({type(e).__name__}); "
            "it may be corrupted or truncated"
        ) from None


def check_finite_state(path: Path, state: dict[str, Any]) -> None:
    """Every floating tensor of a state dict is finite (a diverged run or a damaged file)."""
    for k, v in state.items():
        if isinstance(v, torch.Tensor) and v.is_floating_point() and not bool(v.isfinite().all()):
            raise MelaError(
                f"{path}: weight {k} holds NaN or infinite values; the run diverged or the file "
                "is damaged (use an earlier policy or retrain)"
            )


def resolve_policy_file(path: str | Path) -> Path:
    """A run folder -> its policy.pt; a file -> itself; the name of a shipped policy
    (``fall-recovery``, ``trotting``; :mod:`melacli.policies`) -> its checked package file, unless
    a folder or file of that name exists. Clear errors when missing."""
    from melacli import policies

    p = Path(path)
    if policies.is_shipped_name(path) and not p.exists():
        return policies.shipped_path(str(path))
    if p.is_dir():
        f = p / "policy.pt"
        if not f.exists():
            raise MelaError(
                f"{p}: no policy.pt in this run folder (is it a mela run that has finished or "
                "been interrupted? interrupted runs save one too)"
            )
        return f
    if not p.exists():
        raise MelaError(f"{p}: no such run folder or policy file")
    return p


def load_policy(path: str | Path, expect_arch: str | None = None) -> tuple[torch.nn.Module, dict]:
    """Rebuild an actor from a run folder or a policy file; returns (actor in eval mode, file)."""
    from melacli.nets import build_actor

    f = resolve_policy_file(path)
    blob = _torch_load(f)
    if not isinstance(blob, dict) or blob.get("format") != POLICY_FORMAT:
        kind = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise MelaError(f"{f}: is not a mela policy file (found {kind!r})")
    spec = dict(blob["actor_spec"])
    if expect_arch is not None and spec["arch"] != expect_arch:
        raise MelaError(f"{f}: holds a '{spec['arch']}' policy, expected '{expect_arch}'")
    check_finite_state(f, blob["state_dict"])
    actor = build_actor(**spec)
    actor.load_state_dict(blob["state_dict"])
    actor.eval()
    return actor, blob


def load_checkpoint(run: Path, what: str = "--resume") -> dict[str, Any]:
    """The full training state of a run folder (for ``--resume``; ``what`` names the option
    or field in the errors)."""
    f = Path(run) / "checkpoint.pt"
    if not Path(run).is_dir():
        raise MelaError(f"{what}: {run} is not a run folder")
    if not f.exists():
        raise MelaError(f"{what}: {run} has no checkpoint.pt to resume from")
    try:
        blob = _torch_load(f)
    except MelaError as e:
        raise MelaError(f"{what}: {e}") from None
    if not isinstance(blob, dict) or blob.get("format") != CHECKPOINT_FORMAT:
        kind = blob.get("format") if isinstance(blob, dict) else type(blob).__name__
        raise MelaError(f"{what}: {f}: is not a mela checkpoint (found {kind!r})")
    return blob


def read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise MelaError(f"{path}: not found") from None
    except json.JSONDecodeError as e:
        raise MelaError(f"{path}: invalid JSON ({e.msg} at line {e.lineno})") from None


def new_run_dir(root: Path, stage: str) -> Path:
    """``root/<stage>-YYYYmmdd-HHMMSS`` (suffixed if taken)."""
    base = Path(root) / f"{stage}-{time.strftime('%Y%m%d-%H%M%S')}"
    p, k = base, 1
    while p.exists():
        p = Path(f"{base}-{k}")
        k += 1
    p.mkdir(parents=True)
    return p
