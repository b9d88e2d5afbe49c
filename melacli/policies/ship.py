"""Make a trained run one of mela's shipped policies: ``python -m melacli.policies.ship``.

Copies ``RUN/policy.pt`` to ``melacli/policies/<name>.pt`` and writes ``<name>.json`` with its
sha256, the training command, the git commit of the code that trained it, the run's final
metrics row and any evaluation figures given (``--eval summary.json``). Both files are written
atomically.

    python -m melacli.policies.ship runs/trot trotting \\
        --command "mela pretrain trotting --preset quick --out runs/trot" --commit abc1234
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


def main() -> None:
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
