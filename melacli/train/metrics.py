"""Metrics: a CSV file (always), TensorBoard (when installed) and the learning-curve PNG."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from melacli.checkpoint import atomic_write_bytes, write_failed


class MetricsWriter:
    """Append rows of named scalars to ``metrics.csv``; columns fixed by ``columns``.

    Namespaced names (cleanrl style): ``loss/critic``, ``reward/base_pose``, ``eval/success``.
    """

    def __init__(
        self,
        run_dir: Path,
        columns: list[str],
        resume: bool = False,
        upto: int | None = None,
        name: str = "metrics.csv",
        tensorboard: bool = True,
    ) -> None:
        """``resume``: keep the rows there; ``upto``: only those up to this many samples (the
        checkpoint's), so rows logged after it, before a kill, are not doubled on resume.
        ``name``: the file in ``run_dir``; ``tensorboard``: also log to ``run_dir/tb``."""
        self.path = Path(run_dir) / name
        self.columns = columns
        try:
            if not resume or not self.path.exists():
                atomic_write_bytes(self.path, _csv_text([columns]))
            elif upto is not None:
                self._cut(upto)
        except OSError as e:
            raise write_failed(self.path, e) from None
        self._tb = None
        if not tensorboard:
            return
        try:  # optional
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(Path(run_dir) / "tb"))
        except Exception:
            self._tb = None

    def _cut(self, upto: int) -> None:
        with open(self.path, newline="") as f:
            rows = list(csv.reader(f))
        if not rows:
            rows = [self.columns]
        i = rows[0].index("samples") if "samples" in rows[0] else 0
        keep = [rows[0]]
        for r in rows[1:]:
            n = _int(r[i]) if len(r) > i else None
            if n is not None and n <= upto:
                keep.append(r)
        if len(keep) != len(rows):
            atomic_write_bytes(self.path, _csv_text(keep))

    def write(self, row: dict[str, Any]) -> None:
        try:
            with open(self.path, "a", newline="") as f:
                csv.writer(f).writerow([_cell(row.get(c)) for c in self.columns])
        except OSError as e:
            raise write_failed(self.path, e) from None
        if self._tb is not None:
            step = int(row.get("samples", 0))
            for k, v in row.items():
                if isinstance(v, int | float) and k != "samples" and math.isfinite(float(v)):
                    self._tb.add_scalar(k, float(v), step)

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()


def _csv_text(rows: list[list[str]]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue().encode()


def _int(v: str) -> int | None:
    try:
        return int(float(v))
    except ValueError:
        return None


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def read_metrics(path: Path) -> dict[str, list[float]]:
    """Columns of a metrics.csv as float lists (blank cells -> nan)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    head, body = rows[0], rows[1:]
    out: dict[str, list[float]] = {h: [] for h in head}
    for r in body:
        for h, v in zip(head, r):
            try:
                out[h].append(float(v) if v != "" else math.nan)
            except ValueError:
                out[h].append(math.nan)
    return out


def plot_learning_curve(run_dir: Path, title: str, epoch_samples: int) -> Path | None:
    """Plot training return, eval return and eval success against samples -> PNG."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    m = read_metrics(Path(run_dir) / "metrics.csv")
    if not m or not m.get("samples"):
        return None
    x = np.array(m["samples"]) / epoch_samples
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(x, m.get("train/step_reward", [math.nan] * len(x)), label="train reward per step")
    ev = np.array(m.get("eval/step_reward", [math.nan] * len(x)))
    ok = np.isfinite(ev)
    if ok.any():
        ax[0].plot(x[ok], ev[ok], "o-", label="eval reward per step (deterministic)")
    ax[0].set_xlabel(f"episodes ({epoch_samples} samples)")
    ax[0].set_ylabel("reward per step")
    ax[0].legend()
    sr = np.array(m.get("eval/success", [math.nan] * len(x)))
    ok = np.isfinite(sr)
    if ok.any():
        ax[1].plot(x[ok], sr[ok], "o-", color="C2")
    ax[1].set_ylim(-0.05, 1.05)
    ax[1].set_xlabel(f"episodes ({epoch_samples} samples)")
    ax[1].set_ylabel("eval success rate")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    out = Path(run_dir) / "learning_curve.png"
    atomic_write_bytes(out, buf.getvalue())
    return out
