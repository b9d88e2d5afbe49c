"""``mela sweep``'s runner: every unfinished run of a sweep as a Ray task, watched until done.

Each task declares the CPUs its run really uses (:attr:`RunPlan.cpus`, capped to the largest
node) so Ray never packs more runs on a node than its cores; finished runs are skipped, runs
with a checkpoint resume exactly. Ctrl-C (or SIGTERM) cancels the tasks: waiting ones never
start, running ones get SIGINT through ``ray.cancel`` and save their checkpoint like a Ctrl-C'd
``mela pretrain``; a second Ctrl-C stops them at once. The runner reports progress through a
callback (the CLI owns the terminal) and writes the summary on the way out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from melacli.errors import MelaError
from melacli.sweep.folder import Sweep
from melacli.sweep.spec import RunPlan

STOP_GRACE_S = 300.0
"""How long a Ctrl-C'd sweep waits for its running runs to save (s); a second Ctrl-C cuts it."""


@dataclass
class RunProgress:
    """What the progress table shows of one run."""

    name: str
    setting: str
    seed: int
    state: str = "waiting"
    """waiting | running | finished | skipped (finished before) | interrupted | failed |
    cancelled (never started)."""
    samples: int = 0
    total: int = 0
    samples_per_s: float | None = None
    eval_return: float | None = None
    eval_success: float | None = None
    host: str | None = None
    error: str | None = None


@dataclass
class SweepResult:
    """What a sweep reports when it returns."""

    folder: Path
    runs: list[RunProgress]
    interrupted: bool
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[RunProgress]:
        return [r for r in self.runs if r.state == "failed"]


Report = Callable[[list[RunProgress]], None]


def read_progress(sweep: Sweep, run: RunPlan, prog: RunProgress) -> None:
    """Fill ``prog`` from the run's metrics.csv (its last row and last evaluation)."""
    from melacli.train.metrics import read_metrics

    path = sweep.run_dir(run) / "metrics.csv"
    try:
        m = read_metrics(path)
    except OSError:
        return
    samples = m.get("samples") or []
    if not samples:
        return
    prog.samples = int(samples[-1]) if samples[-1] == samples[-1] else prog.samples
    sps = (m.get("samples_per_s") or [None])[-1]
    prog.samples_per_s = sps if sps is not None and sps == sps else None
    ret = m.get("eval/return") or []
    ok = [i for i, v in enumerate(ret) if v == v]
    if ok:
        prog.eval_return = ret[ok[-1]]
        suc = m.get("eval/success") or []
        prog.eval_success = suc[ok[-1]] if len(suc) > ok[-1] else None


def run_sweep(
    sweep: Sweep,
    address: str | None = None,
    local_cpus: int | None = None,
    report: Report | None = None,
    poll_s: float = 1.0,
) -> SweepResult:
    """Run every unfinished run of ``sweep`` on Ray (local unless ``address``), then write the
    summary (:mod:`melacli.sweep.summary`). Returns how each run ended."""
    from melacli.checkpoint import RunLock
    from melacli.raycluster import connected, largest_node_cpus
    from melacli.sweep.summary import write_summary
    from melacli.sweep.task import run_one
    from melacli.train.runconfig import load_run_config

    lock = RunLock(sweep.folder).acquire("--out")  # one driver per sweep
    try:
        progress = {r.name: RunProgress(r.name, r.setting, r.seed) for r in sweep.runs}
        for r in sweep.runs:
            progress[r.name].total = load_run_config(
                r.stage, r.preset, r.overrides
            ).train.total_samples
            if sweep.finished(r):
                progress[r.name].state = "skipped"
                progress[r.name].host = (sweep.status(r) or {}).get("host")
            read_progress(sweep, r, progress[r.name])
        todo = [r for r in sweep.runs if progress[r.name].state == "waiting"]
        interrupted = False
        if todo:
            with connected(address, local_cpus) as ray:
                interrupted = _drive(
                    ray, sweep, todo, progress, report, poll_s, largest_node_cpus(ray), run_one
                )
        elif report is not None:
            report(list(progress.values()))
        summary = write_summary(sweep)
        return SweepResult(sweep.folder, list(progress.values()), interrupted, summary)
    finally:
        lock.release()


def _drive(
    ray: Any,
    sweep: Sweep,
    todo: list[RunPlan],
    progress: dict[str, RunProgress],
    report: Report | None,
    poll_s: float,
    node_cpus: float,
    run_one: Callable[..., dict[str, Any]],
) -> bool:
    """Submit ``todo`` and watch it; True when Ctrl-C stopped it."""
    task = ray.remote(max_retries=0)(run_one)
    refs: dict[Any, RunPlan] = {}
    for r in todo:
        sweep.status_path(r).unlink(missing_ok=True)  # a stale "running" of a killed sweep
        gpus = 1 if (sweep.spec.device or "").startswith("cuda") else 0
        opts = {"num_cpus": min(r.cpus, node_cpus), "num_gpus": gpus, "name": f"mela:{r.name}"}
        refs[task.options(**opts).remote(r.to_json(), str(sweep.folder.resolve()))] = r
    pending = list(refs)
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=poll_s)
            for ref in done:
                _collect(ray, ref, refs[ref], sweep, progress)
            _poll(sweep, pending, refs, progress)
            if report is not None:
                report(list(progress.values()))
        return False
    except KeyboardInterrupt:
        _stop(ray, pending, refs, sweep, progress, report)
        return True


def _poll(
    sweep: Sweep, pending: list[Any], refs: dict[Any, RunPlan], progress: dict[str, RunProgress]
) -> None:
    """Runs whose task has started (its status says running) and their latest figures."""
    for ref in pending:
        r = refs[ref]
        p = progress[r.name]
        if p.state == "waiting":
            st = sweep.status(r)
            if st and st.get("state") == "running":
                p.state, p.host = "running", st.get("host")
        read_progress(sweep, r, p)


def _collect(
    ray: Any, ref: Any, run: RunPlan, sweep: Sweep, progress: dict[str, RunProgress]
) -> None:
    """Record how a task ended: its status, or the one-line error of a failed run."""
    from ray.exceptions import RayTaskError, TaskCancelledError

    p = progress[run.name]
    try:
        st = ray.get(ref)
        p.state, p.host = st["state"], st.get("host")
    except TaskCancelledError:
        started = (sweep.run_dir(run) / "checkpoint.pt").exists()
        p.state = "interrupted" if started else "cancelled"
    except RayTaskError as e:
        cause = getattr(e, "cause", None)
        p.state = "failed"
        if isinstance(cause, MelaError):
            p.error = str(cause)
        else:
            lines = str(cause or e).strip().splitlines() or [""]
            p.error = f"{type(cause or e).__name__}: {lines[-1][:300]}"
    except Exception as e:  # the worker died (killed, out of memory)
        p.state = "failed"
        p.error = f"{type(e).__name__}: the run's worker died (killed or out of memory)"
    read_progress(sweep, run, p)


def _stop(
    ray: Any,
    pending: list[Any],
    refs: dict[Any, RunPlan],
    sweep: Sweep,
    progress: dict[str, RunProgress],
    report: Report | None,
) -> None:
    """Ctrl-C: cancel every task (running ones save their checkpoint), wait for them to
    return; a second Ctrl-C kills them (their last periodic checkpoint stays)."""
    for ref in pending:
        ray.cancel(ref, force=False)
    deadline = time.monotonic() + STOP_GRACE_S
    try:
        while pending and time.monotonic() < deadline:
            done, pending = ray.wait(pending, num_returns=len(pending), timeout=1.0)
            for ref in done:
                _collect(ray, ref, refs[ref], sweep, progress)
            if report is not None:
                report(list(progress.values()))
    except KeyboardInterrupt:
        pass
    for ref in pending:
        ray.cancel(ref, force=True)
        progress[refs[ref].name].state = "interrupted"
