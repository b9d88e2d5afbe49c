"""One run of a sweep, as a Ray task runs it: the same runner ``mela pretrain``/``cotrain`` and
``--resume`` call, in the run's own folder, then its status file.

Plain Python (no Ray here but the node id), so a test can call it in-process too.
"""

from __future__ import annotations

import os
import shutil
import socket
import time
from pathlib import Path
from typing import Any

from melacli.errors import MelaError


def run_one(plan: dict[str, Any], sweep_dir: str) -> dict[str, Any]:
    """Train (or finish) one run of the sweep in ``sweep_dir``; returns its status dict.

    A folder with a checkpoint is resumed exactly (``stages.resume``); one a killed run left
    before its first checkpoint is cleared and started again (after taking its lock, so a run
    still training there is never touched); otherwise a new run starts. Ctrl-C of the sweep
    reaches the task as SIGINT (``ray.cancel``): the trainer saves and returns interrupted.
    """
    from melacli.checkpoint import RunLock, atomic_write_json
    from melacli.sweep.spec import RunPlan
    from melacli.train import stages
    from melacli.train.runconfig import load_run_config

    run = RunPlan.from_json(plan)
    sweep = Path(sweep_dir)
    if not (sweep / "sweep.json").exists():
        raise MelaError(
            f"--out: {sweep} is not visible on node {socket.gethostname()}; on a cluster the "
            "sweep folder must be on a file system every node mounts (e.g. NFS)",
            exit_code=1,
        )
    run_dir = sweep / "runs" / run.name
    device = _spec_device(sweep)
    t0 = time.time()
    status_path = sweep / "status" / f"{run.name}.json"
    atomic_write_json(status_path, {"name": run.name, "state": "running", **where()})
    try:
        if (run_dir / "checkpoint.pt").exists():
            how = "resumed"
            res = stages.resume(run_dir, device, None, expect_stage=run.stage)
        else:
            how = "started"
            if run_dir.exists():  # killed before its first checkpoint: nothing to resume
                RunLock(run_dir).acquire("sweep").release()
                shutil.rmtree(run_dir)
            cfg = load_run_config(run.stage, run.preset, run.overrides)
            if run.command == "cotrain":
                assert run.fall_recovery is not None and run.trotting is not None
                res = stages.cotrain(
                    cfg,  # type: ignore[arg-type]
                    Path(run.fall_recovery),
                    Path(run.trotting),
                    run_dir.parent,
                    run_dir,
                    device,
                )
            else:
                res = stages.pretrain(run.stage, cfg, run_dir.parent, run_dir, device)  # type: ignore[arg-type]
    except BaseException as e:  # the status says why it stopped; Ray reports the error
        state = "cancelled" if isinstance(e, KeyboardInterrupt) else "failed"
        why = str(e) if isinstance(e, MelaError) else type(e).__name__
        atomic_write_json(status_path, {"name": run.name, "state": state, "error": why, **where()})
        raise
    status = {
        "name": run.name,
        "state": "interrupted" if res.interrupted else "finished",
        "how": how,
        "samples": res.samples,
        "wall_s": res.wall_s,
        "task_s": time.time() - t0,
        "last_eval": res.last_eval,
        **where(),
    }
    atomic_write_json(status_path, status)
    return status


def where() -> dict[str, Any]:
    """The node (Ray node id, host name) and process this task runs in."""
    node = None
    try:
        import ray

        if ray.is_initialized():
            node = ray.get_runtime_context().get_node_id()
    except ImportError:  # pragma: no cover - called in-process without ray
        pass
    return {"node_id": node, "host": socket.gethostname(), "pid": os.getpid()}


def _spec_device(sweep: Path) -> str | None:
    from melacli.checkpoint import read_json

    return read_json(sweep / "sweep.json")["spec"].get("device")
