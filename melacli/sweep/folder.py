"""The sweep folder: the resolved grid, one ordinary run folder per run, each run's status.

Layout::

    SWEEP/sweep.json            format, mela version, created, the spec and every run's plan
    SWEEP/runs/<name>/          an ordinary run folder (config.json, metrics.csv, checkpoint.pt,
                                policy.pt, ...): ``mela eval --policy``, ``--resume`` work on it
    SWEEP/status/<name>.json    written by the run's task when its runner returns: state
                                (finished | interrupted), samples, wall_s (s), last evaluation,
                                node id and host it ran on
    SWEEP/summary.json          final evaluation of every run, mean/std/min/max per setting
    SWEEP/learning_curves.png   evaluation return and success against samples, mean and
                                min-max band across seeds, one line per setting

On a cluster SWEEP must be on a file system every node mounts (NFS or the like): the runs write
their folders there and the driver reads their metrics from there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from melacli import __version__
from melacli.errors import MelaError
from melacli.sweep.spec import RunPlan, SweepSpec, expand, make_spec

SWEEP_FORMAT = "mela-sweep"


@dataclass
class Sweep:
    """An opened sweep folder: where it is, what it runs."""

    folder: Path
    spec: SweepSpec
    runs: list[RunPlan]

    def run_dir(self, run: RunPlan) -> Path:
        return self.folder / "runs" / run.name

    def status_path(self, run: RunPlan) -> Path:
        return self.folder / "status" / f"{run.name}.json"

    def status(self, run: RunPlan) -> dict[str, Any] | None:
        """The status its task wrote when the run last returned, or None."""
        import json

        try:
            return json.loads(self.status_path(run).read_text())
        except (OSError, ValueError):
            return None

    def finished(self, run: RunPlan) -> bool:
        """A run whose task returned finished and whose folder still holds its policy."""
        st = self.status(run)
        return (
            bool(st and st.get("state") == "finished")
            and (self.run_dir(run) / "policy.pt").exists()
        )


def default_folder(spec: SweepSpec, root: Path = Path("sweeps")) -> Path:
    """``sweeps/<command>-<stage>-YYYYmmdd-HHMMSS`` (suffixed if taken)."""
    what = spec.stage if spec.command == "pretrain" else "cotrain"
    base = root / f"sweep-{what}-{time.strftime('%Y%m%d-%H%M%S')}"
    p, k = base, 1
    while p.exists():
        p = Path(f"{base}-{k}")
        k += 1
    return p


def open_sweep(folder: Path, spec: SweepSpec | None) -> Sweep:
    """Open (resume) the sweep in ``folder`` or create it from ``spec``.

    A folder with a ``sweep.json`` must hold the same spec (or ``spec`` is None: re-run it as
    stored); a new folder gets ``sweep.json`` written atomically before anything starts.
    """
    from melacli.checkpoint import atomic_write_json, prepare_output_dir, read_json

    folder = Path(folder)
    stored_path = folder / "sweep.json"
    if stored_path.exists():
        data = read_json(stored_path)
        if not isinstance(data, dict) or data.get("format") != SWEEP_FORMAT:
            raise MelaError(f"--out: {stored_path} is not a mela sweep file")
        stored = make_spec(data["spec"], where=str(stored_path))
        if spec is not None and spec != stored:
            diff = [k for k in SweepSpec.model_fields if getattr(spec, k) != getattr(stored, k)]
            raise MelaError(
                f"--out: {folder} holds a different sweep ({', '.join(diff)} differ); give a new "
                "--out, or repeat that sweep (`mela sweep --out DIR` alone resumes it)"
            )
        runs = [RunPlan.from_json(r) for r in data["runs"]]
        return Sweep(folder, stored, runs)
    if spec is None:
        raise MelaError(
            f"--out: {folder} holds no sweep.json; give the sweep to start "
            "(e.g. mela sweep pretrain fall-recovery --seeds 0,1 --out DIR)"
        )
    if folder.is_dir() and any(folder.iterdir()):
        raise MelaError(
            f"--out: {folder} exists, is not empty and holds no sweep.json; choose a new folder"
        )
    runs = expand(spec)  # validates every run's config before the folder is made
    prepare_output_dir(folder, "--out")
    atomic_write_json(
        stored_path,
        {
            "format": SWEEP_FORMAT,
            "version": 1,
            "mela_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "spec": spec.model_dump(mode="json"),
            "runs": [r.to_json() for r in runs],
        },
    )
    return Sweep(folder, spec, runs)
