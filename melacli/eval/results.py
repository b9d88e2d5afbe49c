"""The per-scenario summary (``summary.json``) and the per-episode traces (``traces.h5``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from melacli import __version__
from melacli.eval import metrics as em
from melacli.eval.rollout import EpisodeResult
from melacli.eval.scenarios import Scenario, ScenarioParams

SCHEMA_VERSION = 1
TRACES_FORMAT = "mela-eval-traces"
SUMMARY_FORMAT = "mela-eval-summary"


def _stats(values: list[Any]) -> dict[str, float | int | None]:
    x = np.array(
        [float(v) for v in values if v is not None and not isinstance(v, bool)], dtype=np.float64
    )
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "median": None, "std": None, "min": None, "max": None, "n": 0}
    return {
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "std": float(x.std()),
        "min": float(x.min()),
        "max": float(x.max()),
        "n": int(x.size),
    }


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def summarise(scenario: Scenario, params: ScenarioParams, results: list[EpisodeResult]) -> dict:
    """One scenario's entry of summary.json."""
    n = len(results)
    k = sum(r.success for r in results)
    lo, hi = em.wilson_interval(k, n)
    keys: list[str] = []
    for r in results:
        keys += [x for x in r.metrics if x not in keys]
    metrics = {key: _stats([r.metrics.get(key) for r in results]) for key in keys}
    metrics["falls"]["total"] = int(sum(int(r.metrics.get("falls") or 0) for r in results))
    return _clean(
        {
            "description": scenario.description,
            "task": scenario.task,
            "params": params.model_dump(),
            "success_rule": scenario.success_rule,
            "episodes": n,
            "successes": k,
            "success_rate": k / n if n else None,
            "success_ci95": [lo, hi],
            "diverged": int(sum(r.diverged for r in results)),
            "metrics": metrics,
            "per_episode": [
                {
                    "episode": r.episode,
                    "seed": r.seed,
                    "init_pose": r.trace.info.get("init_pose"),
                    "success": r.success,
                    **r.metrics,
                }
                for r in results
            ],
        }
    )


# -------------------------------------------------------------------------------------- files
def write_summary(path: Path, summary: dict[str, Any]) -> Path:
    """Write summary.json atomically."""
    from melacli.checkpoint import atomic_write_json

    atomic_write_json(path, summary)
    return path


def write_traces(path: Path, header: dict[str, Any], groups: list[tuple[Scenario, Any, list]]):
    """Write traces.h5 (layout in the module docstring): built in memory, then written through a
    temp file and os.replace (HDF5 writing to a failing disk crashes; Python's write errors)."""
    import io

    import h5py

    from melacli.checkpoint import atomic_write_bytes

    path = Path(path)
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        f.attrs["format"] = TRACES_FORMAT
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["mela_version"] = __version__
        f.attrs["created"] = header["created"]
        f.attrs["policy"] = json.dumps(header["policy"])
        f.attrs["seed"] = int(header["seed"])
        f.attrs["episodes"] = int(header["episodes"])
        f.attrs["config"] = json.dumps(_clean(header["config"]))
        f.attrs["fields"] = json.dumps({k: list(v) for k, v in em.TRACE_FIELDS.items()})
        for scen, params, results in groups:
            g = f.create_group(scen.name)
            g.attrs["task"] = scen.task
            g.attrs["description"] = scen.description
            g.attrs["params"] = json.dumps(_clean(params.model_dump()))
            g.attrs["success_rule"] = scen.success_rule
            for r in results:
                e = g.create_group(f"episode_{r.episode:04d}")
                e.attrs["episode"] = r.episode
                e.attrs["seed"] = r.seed
                e.attrs["init_pose"] = str(r.trace.info.get("init_pose", ""))
                e.attrs["start_upright"] = bool(r.trace.info.get("start_upright", True))
                e.attrs["success"] = r.success
                e.attrs["diverged"] = r.diverged
                t_d = r.metrics.get("disturbance_s")
                e.attrs["disturbance_s"] = float("nan") if t_d is None else float(t_d)
                e.attrs["metrics"] = json.dumps(_clean(r.metrics))
                for k, a in r.trace.data.items():
                    ds = e.create_dataset(k, data=a, compression="gzip", compression_opts=4)
                    shape, meaning = em.TRACE_FIELDS[k]
                    ds.attrs["shape"] = shape
                    ds.attrs["meaning"] = meaning
                rt = e.create_group("reward_terms")
                for k, a in r.trace.reward_terms.items():
                    rt.create_dataset(k, data=a)
    atomic_write_bytes(path, buf.getvalue())
    return path
