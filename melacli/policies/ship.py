"""Make a trained run one of mela's shipped policies: ``python -m melacli.policies.ship``.

Copies ``RUN/policy.pt`` to ``melacli/policies/<name>.pt`` and writes ``<name>.json`` with its
sha256, the training command, the git commit of the code that trained it, the run's final
metrics row and any evaluation figures given (``--eval summary.json``). Both files are written
atomically.

    python -m melacli.policies.ship runs/trot trotting \\
        --command "mela pretrain trotting --preset quick --out runs/trot" --commit abc1234

``amend`` changes how a shipped policy is deployed without retraining it: it sets an entry of
the file's observation record (today ``goal_obs_max_m``, ``env.goal_obs_max_m``, which the
evaluation's env adopts) and appends to the record what was set, when, at which commit, why,
and the figures measured with it; the training command and commit stay as they were.

    python -m melacli.policies.ship amend mela --goal-obs-max 1.5 --commit abc1234 \\
        --note "far goals stalled it" --eval evals/goal-reaching/summary.json
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from melacli.checkpoint import atomic_write_json
from melacli.policies import NAMES, POLICY_DIR, file_sha256


def _last_metrics(run: Path) -> dict[str, str]:
    f = run / "metrics.csv"
    if not f.exists():
        return {}
    rows = list(csv.DictReader(open(f)))
    return {k: v for k, v in rows[-1].items() if v != ""} if rows else {}


def _eval_figures(summary: Path) -> dict[str, Any]:
    data = json.loads(summary.read_text())
    out: dict[str, Any] = {"policy": data.get("policy"), "seed": data.get("seed")}
    for name, sc in data.get("scenarios", {}).items():
        out[name] = {
            "episodes": sc.get("episodes"),
            "success_rate": sc.get("success_rate"),
            "success_ci95": sc.get("success_ci95"),
            "metrics": {k: v.get("mean") for k, v in sc.get("metrics", {}).items()},
        }
    return out


def ship(run: Path, name: str, command: str, commit: str, evals: list[Path] | None = None) -> Path:
    """Install ``run``'s policy as the shipped ``name``; returns the written ``.pt`` path."""
    if name not in NAMES:
        raise SystemExit(f"name: '{name}' must be one of {', '.join(NAMES)}")
    src = run / "policy.pt" if run.is_dir() else run
    if not src.exists():
        raise SystemExit(f"{src}: no policy.pt")
    dest = POLICY_DIR / f"{name}.pt"
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dest)
    rec = {
        "name": name,
        "file": dest.name,
        "sha256": file_sha256(dest),
        "bytes": dest.stat().st_size,
        "command": command,
        "commit": commit,
        "shipped": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "final_metrics": _last_metrics(run if run.is_dir() else run.parent),
        "evaluations": [_eval_figures(e) for e in (evals or [])],
    }
    atomic_write_json(POLICY_DIR / f"{name}.json", rec)
    return dest


def amend(
    name: str, goal_obs_max_m: float, commit: str, note: str, evals: list[Path] | None = None
) -> Path:
    """Set ``goal_obs_max_m`` in the shipped ``name``'s observation record (file and record
    rewritten atomically); returns the ``.pt`` path."""
    from melacli.checkpoint import _torch_load, atomic_torch_save
    from melacli.policies import record, shipped_path

    if goal_obs_max_m < 0:
        raise SystemExit(f"--goal-obs-max: {goal_obs_max_m} must be >= 0 (m; 0: the raw goal)")
    path = shipped_path(name)
    blob = _torch_load(path)
    blob.setdefault("meta", {}).setdefault("observation", {})["goal_obs_max_m"] = goal_obs_max_m
    atomic_torch_save(path, blob)
    rec = record(name)
    rec["sha256"], rec["bytes"] = file_sha256(path), path.stat().st_size
    rec.setdefault("deployment", []).append(
        {
            "observation": {"goal_obs_max_m": goal_obs_max_m},
            "set": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "commit": commit,
            "note": note,
            "evaluations": [_eval_figures(e) for e in (evals or [])],
        }
    )
    atomic_write_json(POLICY_DIR / f"{name}.json", rec)
    return path


def _amend_main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m melacli.policies.ship amend")
    ap.add_argument("name", choices=NAMES)
    ap.add_argument("--goal-obs-max", type=float, required=True, help="env.goal_obs_max_m (m)")
    ap.add_argument("--commit", required=True, help="git commit of the code that measured it")
    ap.add_argument("--note", required=True, help="why")
    ap.add_argument("--eval", type=Path, action="append", default=[], help="summary.json")
    a = ap.parse_args(argv)
    print(amend(a.name, a.goal_obs_max, a.commit, a.note, a.eval))


def main() -> None:
    import sys

    if sys.argv[1:2] == ["amend"]:
        _amend_main(sys.argv[2:])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="run folder (or its policy.pt)")
    ap.add_argument("name", choices=NAMES)
    ap.add_argument("--command", required=True, help="the exact command that trained it")
    ap.add_argument("--commit", required=True, help="git commit of the code that trained it")
    ap.add_argument("--eval", type=Path, action="append", default=[], help="summary.json")
    a = ap.parse_args()
    print(ship(a.run, a.name, a.command, a.commit, a.eval))


if __name__ == "__main__":
    main()
