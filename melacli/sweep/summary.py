"""The sweep's summary: every run's final evaluation, per setting the mean and spread across
seeds (``summary.json``), and the learning curves of every setting (``learning_curves.png``).

Everything is read back from the run folders' ``metrics.csv``, so the summary of a sweep can be
rebuilt at any time (``mela sweep --out DIR --summary-only``) and equals what the runs logged.
"""

from __future__ import annotations

import io
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from melacli.sweep.folder import Sweep

SUMMARY_FORMAT = "mela-sweep-summary"
EVAL_KEYS = ("eval/return", "eval/success", "eval/step_reward", "eval/length", "eval/stand_time")
"""The final-evaluation figures: mean return, success share (0-1), reward per 40 ms step,
episode length (steps), time to stand (s; fall recovery)."""


def _finite(v: float | None) -> bool:
    return v is not None and math.isfinite(v)


def run_record(sweep: Sweep, run: Any) -> dict[str, Any]:
    """One run's row: its state, samples, wall time (s) and last evaluation figures."""
    from melacli.train.metrics import read_metrics

    path = sweep.run_dir(run) / "metrics.csv"
    m = read_metrics(path) if path.exists() else {}
    status = sweep.status(run) or {}
    rec: dict[str, Any] = {
        "name": run.name,
        "setting": run.setting,
        "seed": run.seed,
        "state": "finished" if sweep.finished(run) else status.get("state", "not started"),
        "samples": int(m["samples"][-1]) if m.get("samples") else 0,
        "wall_s": status.get("wall_s"),
        "host": status.get("host"),
        "node_id": status.get("node_id"),
        "error": status.get("error"),
        "eval_samples": None,
        "eval": {},
        "command": run.argv,
    }
    ret = m.get("eval/return") or []
    rows = [i for i, v in enumerate(ret) if _finite(v)]
    if rows:
        i = rows[-1]
        rec["eval_samples"] = int(m["samples"][i])
        have = [k for k in EVAL_KEYS if len(m.get(k, [])) > i]
        rec["eval"] = {k: (m[k][i] if _finite(m[k][i]) else None) for k in have}
    return rec


def spread(values: list[float]) -> dict[str, Any]:
    """mean, std (sample, ddof 1; None for one value), min, max and n of ``values``."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {
        "mean": float(a.mean()),
        "std": float(a.std(ddof=1)) if a.size > 1 else None,
        "min": float(a.min()),
        "max": float(a.max()),
        "n": int(a.size),
    }


def summarise(sweep: Sweep) -> dict[str, Any]:
    """The summary dict (see the module docstring); only finished runs enter the statistics."""
    records = [run_record(sweep, r) for r in sweep.runs]
    settings: list[dict[str, Any]] = []
    for setting in dict.fromkeys(r.setting for r in sweep.runs):
        mine = [r for r in records if r["setting"] == setting]
        done = [r for r in mine if r["state"] == "finished"]
        metrics = {
            k: spread([r["eval"][k] for r in done if _finite(r["eval"].get(k))]) for k in EVAL_KEYS
        }
        settings.append(
            {
                "setting": setting,
                "runs": len(mine),
                "finished": len(done),
                "seeds": [r["seed"] for r in done],
                "metrics": metrics,
            }
        )
    return {
        "format": SUMMARY_FORMAT,
        "version": 1,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "sweep": str(sweep.folder),
        "command": sweep.spec.command,
        "stage": sweep.spec.stage,
        "runs": records,
        "settings": settings,
        "files": {"curves": "learning_curves.png"},
    }


def write_summary(sweep: Sweep) -> dict[str, Any]:
    """Write ``summary.json`` and ``learning_curves.png`` atomically; returns the summary."""
    from melacli.checkpoint import atomic_write_json

    summary = summarise(sweep)
    if plot_curves(sweep, sweep.folder / "learning_curves.png") is None:
        summary["files"] = {}
    atomic_write_json(sweep.folder / "summary.json", summary)
    return summary


def setting_curves(sweep: Sweep, key: str) -> dict[str, tuple[np.ndarray, ...]]:
    """Per setting, ``key`` against samples across its seeds: (samples (K,), mean (K,),
    min (K,), max (K,), n (K,)) over the evaluation points any seed reached."""
    from melacli.train.metrics import read_metrics

    out: dict[str, tuple[np.ndarray, ...]] = {}
    for setting in dict.fromkeys(r.setting for r in sweep.runs):
        points: dict[int, list[float]] = {}
        for r in sweep.runs:
            path = sweep.run_dir(r) / "metrics.csv"
            if r.setting != setting or not path.exists():
                continue
            m = read_metrics(path)
            for s, v in zip(m.get("samples", []), m.get(key, [])):
                if _finite(v) and _finite(s):
                    points.setdefault(int(s), []).append(v)
        if points:
            xs = np.array(sorted(points))
            vals = [np.asarray(points[x]) for x in xs]
            out[setting] = (
                xs,
                np.array([v.mean() for v in vals]),
                np.array([v.min() for v in vals]),
                np.array([v.max() for v in vals]),
                np.array([v.size for v in vals]),
            )
    return out


def plot_curves(sweep: Sweep, path: Path) -> Path | None:
    """Evaluation return and success against samples: per setting the mean across seeds and
    the min-max band. None (nothing written) before any run has evaluated."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from melacli.checkpoint import atomic_write_bytes

    panels = [("eval/return", "evaluation return"), ("eval/success", "evaluation success")]
    curves = {k: setting_curves(sweep, k) for k, _ in panels}
    if not any(curves.values()):
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, (key, label) in zip(axes, panels):
        for i, (setting, (x, mean, lo, hi, n)) in enumerate(curves[key].items()):
            color = f"C{i % 10}"
            ax.plot(x, mean, "o-", ms=3, color=color, label=f"{setting} (n={int(n.max())})")
            ax.fill_between(x, lo, hi, color=color, alpha=0.2, linewidth=0)
        ax.set_xlabel("samples")
        ax.set_ylabel(label)
        if key == "eval/success":
            ax.set_ylim(-0.05, 1.05)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{sweep.folder.name}: mean across seeds, band min-max")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path
