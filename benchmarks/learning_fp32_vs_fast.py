"""Does the fast configuration learn as well as plain fp32? Same preset, same seeds, same samples.

For each seed this trains two stage-1 experts with ``mela pretrain``: the preset as it is (bf16
autocast, overlapped learner, env worker process) and the same preset in plain fp32
(``sac.autocast_bf16=false``: the only setting that changes the numbers; overlap and env
processes give identical results by construction). Then it prints, per run and per
configuration, the last evaluation (success share over the deterministic evaluation poses,
return), the best evaluation, the first sample count at which every evaluation episode stood up,
the mean training return over the last 10 % of samples, and the wall time.

    python benchmarks/learning_fp32_vs_fast.py --seeds 0 1 --out runs/compare --parallel 2
    python benchmarks/learning_fp32_vs_fast.py --summarise runs/compare/*   # tables only

Finished runs are skipped and interrupted ones resumed, so the command can be re-run. On the
2-core development machine one quick fall-recovery run (300k samples) takes ~16 min alone in
bf16 and ~25 min in fp32; two side by side take roughly 1.5x as long each.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

from melacli.train.metrics import read_metrics


def _columns(run: Path) -> dict[str, list[float]]:
    return read_metrics(run / "metrics.csv")


def _finished(run: Path) -> bool:
    if not (run / "metrics.csv").exists() or not (run / "config.json").exists():
        return False
    total = json.loads((run / "config.json").read_text())["train"]["total_samples"]
    samples = _columns(run).get("samples", [])
    return bool(samples) and int(samples[-1]) >= total


def summarise(run: Path) -> dict[str, object]:
    """The figures of one run folder (see the module docstring)."""
    cfg = json.loads((run / "config.json").read_text())
    cols = _columns(run)
    samples = cols.get("samples", [])
    success = cols.get("eval/success", [])
    evals = [i for i, v in enumerate(success) if not math.isnan(v)]
    total = int(cfg["train"]["total_samples"])
    tail = [v for v in cols.get("train/return", []) if not math.isnan(v)]
    tail = tail[-max(1, len(tail) // 10) :]
    first_all = next((int(samples[i]) for i in evals if success[i] >= 1.0), None)
    returns = cols.get("eval/return", [])
    return {
        "run": str(run),
        "config": "bf16 (fast)" if cfg["sac"]["autocast_bf16"] else "fp32 (plain)",
        "seed": cfg["train"]["seed"],
        "samples": int(samples[-1]) if samples else 0,
        "total": total,
        "last_success": success[evals[-1]] if evals else None,
        "last_return": returns[evals[-1]] if evals else None,
        "best_success": max((success[i] for i in evals), default=None),
        "first_all_up": first_all,
        "train_return_last10pct": statistics.fmean(tail) if tail else None,
        "wall_min": cols["wall_s"][-1] / 60 if samples else None,
    }


def _print(rows: list[dict[str, object]]) -> None:
    keys = ["config", "seed", "samples", "last_success", "last_return", "best_success",
            "first_all_up", "train_return_last10pct", "wall_min"]  # fmt: skip
    print(" | ".join(keys))
    for r in sorted(rows, key=lambda r: (str(r["config"]), int(r["seed"]))):  # type: ignore[arg-type]
        print(" | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
    for config in sorted({str(r["config"]) for r in rows}):
        group = [r for r in rows if r["config"] == config]
        means = {
            k: statistics.fmean(float(r[k]) for r in group if r[k] is not None)  # type: ignore[arg-type]
            for k in ("last_success", "last_return", "train_return_last10pct")
            if any(r[k] is not None for r in group)
        }
        figures = ", ".join(f"{k} {v:.3g}" for k, v in means.items())
        print(f"mean of {len(group)} {config}: {figures}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stage", default="fall-recovery")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out", type=Path, default=Path("runs/compare"))
    ap.add_argument("--parallel", type=int, default=1, help="runs side by side")
    ap.add_argument("--summarise", type=Path, nargs="+", help="only print these run folders")
    args = ap.parse_args()
    if args.summarise:
        _print([summarise(r) for r in args.summarise if (r / "metrics.csv").exists()])
        return
    jobs: list[tuple[Path, list[str]]] = []
    for seed in args.seeds:
        for name, extra in (("fast", []), ("fp32", ["--set", "sac.autocast_bf16=false"])):
            run = args.out / f"{args.stage}-{name}-s{seed}"
            if _finished(run):
                continue
            base = ["mela", "pretrain", args.stage]
            if (run / "checkpoint.pt").exists():
                cmd = [*base, "--resume", str(run)]
            else:
                cmd = [*base, "--preset", args.preset, "--set", f"train.seed={seed}", *extra]
                cmd += ["--out", str(run)]
            jobs.append((run, cmd))
    args.out.mkdir(parents=True, exist_ok=True)
    running: list[subprocess.Popen[bytes]] = []
    for run, cmd in jobs:
        while len(running) >= max(1, args.parallel):
            running.pop(0).wait()
        print("running:", " ".join(cmd), file=sys.stderr)
        log = open(run.with_suffix(".log"), "wb")  # noqa: SIM115 - closed with the process
        running.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT))
    for p in running:
        p.wait()
    runs = [args.out / f"{args.stage}-{n}-s{s}" for s in args.seeds for n in ("fast", "fp32")]
    _print([summarise(r) for r in runs if (r / "metrics.csv").exists()])


if __name__ == "__main__":
    main()
