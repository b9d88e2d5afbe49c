"""Peak resident memory of paper-scale training: stage 1 with a full 1e6 replay, stage 2 with
eight MELA experts.

Each case runs in a fresh Python subprocess (see :func:`melacli.bench.train.run_isolated`):
it builds the :class:`~melacli.train.trainer.Trainer` of the preset, fills the replay to ``fill``
transitions at once with random data of the right shapes (``add_batch`` in chunks: every page
of the buffer becomes resident, as after ``fill`` real samples), then runs the real loop for
``steps`` more samples (acting, env steps, SAC updates at the preset's rate, metrics rows) with
``checkpoints`` checkpoints on the way (each serialises the whole replay, as a long run does
every ``train.checkpoint_every`` samples); it ends as every run does: one evaluation episode, a
last checkpoint and the learning-curve plot. Stage 2 builds its actor as ``mela cotrain`` does,
from two random stage-1 experts saved as policy files.

Figures per row (MiB): resident memory after building (``rss_built_mb``) and after filling
(``rss_filled_mb``), the peak up to the first metrics row (``peak_loop_mb``: acting and
updating with a full replay, before any checkpoint), the resident memory at each metrics row
and at the end (``rss_rows_mb``, ``rss_end_mb``: what the checkpoints leave behind) and the
peak of the whole process (``peak_rss_mb``) against ``target_mb`` (2 GiB stage 1, 3 GiB
stage 2).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

from melacli.bench.isolated import Progress, run_isolated
from melacli.errors import MelaError

TARGETS_MB = {"pretrain": 2048.0, "cotrain": 3072.0}
_CHUNK = 50_000


def rss_mb() -> float | None:
    """Current resident memory of this process (MiB; None where /proc is missing)."""
    import os

    try:
        with open("/proc/self/statm") as f:
            pages = int(f.read().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return pages * os.sysconf("SC_PAGE_SIZE") / (1024 * 1024)


def _fill(replay: Any, n: int, seed: int = 0) -> None:
    """Append ``n`` random transitions of the replay's shapes (chunks of 50k)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    done = 0
    while done < n:
        k = min(_CHUNK, n - done)
        obs = rng.standard_normal((k, replay.obs_dim), dtype=np.float32)
        replay.add_batch(
            obs,
            rng.uniform(-1, 1, (k, replay.act_dim)).astype(np.float32),
            rng.random(k, dtype=np.float32),
            obs + 0.01,
            rng.random(k) < 0.001,
        )
        done += k


def _random_expert(cotrain_cfg: Any, stage: str, path: Path, seed: int) -> None:
    """Save a randomly initialised stage-1 expert of ``stage`` (with the stage-2 config's
    expert sizes) as a policy file."""
    from melacli.checkpoint import save_policy
    from melacli.interface import make_meta
    from melacli.train.runconfig import load_run_config
    from melacli.train.stages import expert_actor

    actor = expert_actor(cotrain_cfg, seed)
    config = load_run_config(stage, "paper").model_dump(mode="json")
    save_policy(path, actor, make_meta("pretrain", stage, config, actor.spec), config)


def memory_run(
    kind: str,
    preset: str | None,
    overrides: list[str],
    fill: int,
    steps: int,
    experts: int = 8,
    checkpoints: int = 2,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """One case in this process: ``kind`` is 'pretrain' (fall recovery) or 'cotrain'.

    The loop checkpoints every ``steps // checkpoints`` samples (and once more at the end, as
    every run does) and writes a metrics row every half of that, so the first row's peak is
    that of acting and updating alone."""
    from melacli.env.procvec import ProcVectorEnv
    from melacli.train.runconfig import load_run_config
    from melacli.train.runtime import peak_rss_mb
    from melacli.train.stages import cotrain_actor, expert_actor
    from melacli.train.trainer import Trainer

    stage = "cotrain" if kind == "cotrain" else "fall-recovery"
    total = fill + steps
    never = 10 * total
    every = max(steps // max(checkpoints, 1), 2) if checkpoints > 0 else never
    bench = [
        f"train.total_samples={total}",
        f"train.eval_every={never}",
        f"train.checkpoint_every={every}",
        f"train.log_every={max(every // 2, 1) if checkpoints > 0 else steps}",
        "train.eval_episodes=1",
        "sac.warmup=0",  # the replay is full already: act and update from the first step
    ]
    if kind == "cotrain":
        bench.append(f"experts={experts}")
    cfg = load_run_config(stage, preset, [*overrides, *bench])
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mela-bench-memory-") as tmp:
        root = Path(tmp)
        if kind == "cotrain":
            fr, tr = root / "fall-recovery.pt", root / "trotting.pt"
            _random_expert(cfg, "fall-recovery", fr, 1)
            _random_expert(cfg, "trotting", tr, 2)
            actor, meta = cotrain_actor(cfg, fr, tr)
            (root / "run").mkdir()
            trainer = Trainer(cfg, actor, root / "run", "cotrain", "cotrain", extra_meta=meta)
            arch = f"{cfg.architecture}, {cfg.experts} experts"
        else:
            actor = expert_actor(cfg, cfg.train.seed)
            (root / "run").mkdir()
            trainer = Trainer(cfg, actor, root / "run", "pretrain", stage)
            arch = "expert"
        built = rss_mb()
        if progress is not None:
            progress(f"filling the replay with {fill:,} transitions")
        _fill(trainer.replay, fill)
        trainer.samples = fill
        filled = rss_mb()
        loop_peak: list[float] = []
        row_rss: list[float | None] = []
        saves = [0]
        original_save = trainer.save

        def counted_save(obs: Any) -> None:
            saves[0] += 1
            original_save(obs)

        trainer.save = counted_save  # type: ignore[method-assign]

        worker_peaks: list[float] = [0.0]

        def report(row: dict[str, Any]) -> None:
            loop_peak.append(float(row["peak_rss_mb"]))
            row_rss.append(rss_mb())
            if isinstance(trainer.venv, ProcVectorEnv):
                worker_peaks.extend(m for m in trainer.venv.worker_peak_rss_mb() if m is not None)

        if progress is not None:
            progress(f"{steps:,} samples with updates, then evaluation and checkpoint")
        updates0 = trainer.sac.n_updates
        trainer.run(report=report)
        rss_end = rss_mb()
        workers = cfg.train.env_processes
        updates = trainer.sac.n_updates - updates0
        replay_mb = sum(a.nbytes for a in trainer.replay.data.values()) / (1024 * 1024)
        capacity = trainer.replay.capacity
        size = len(trainer.replay)
        ckpt_mb = (root / "run" / "checkpoint.pt").stat().st_size / (1024 * 1024)
    params = sum(p.numel() for p in actor.parameters()) + sum(
        p.numel() for p in trainer.sac.critic.parameters()
    )
    return {
        "stage": stage,
        "arch": arch,
        "replay_capacity": capacity,
        "replay_size": size,
        "replay_mb": replay_mb,
        "checkpoint_mb": ckpt_mb,
        "params": params,
        "samples": steps,
        "updates": updates,
        "batch": cfg.sac.batch_size,
        "rss_built_mb": built,
        "rss_filled_mb": filled,
        "peak_loop_mb": loop_peak[0] if loop_peak else None,
        "rss_rows_mb": row_rss,
        "rss_end_mb": rss_end,
        "checkpoints_written": saves[0],
        "peak_at_end_mb": peak_rss_mb(),
        "env_processes": workers,
        "env_worker_peak_mb": max(worker_peaks),
        "wall_s": time.perf_counter() - t0,
    }


def bench_memory(
    fill: int = 1_000_000,
    steps: int = 400,
    experts: int = 8,
    pretrain_preset: str | None = "paper",
    cotrain_preset: str | None = "paper",
    overrides: list[str] | None = None,
    include_cotrain: bool = True,
    checkpoints: int = 2,
    progress: Progress | None = None,
) -> list[dict[str, Any]]:
    """Peak resident memory of stage 1 and stage 2 with a full replay, each in a subprocess.

    Args:
        fill: transitions put in the replay before the loop (the preset's ``buffer_size``
            caps the capacity; the paper's is 1e6).
        steps: samples collected by the real loop afterwards (updates at the preset's rate).
        experts: stage-2 experts.
        pretrain_preset / cotrain_preset: presets of the two cases.
        overrides: ``--set`` overrides applied to both cases.
        include_cotrain: also run the stage-2 case.
        checkpoints: checkpoints written during the loop (0: only the final one).
        progress: called with status lines.

    Returns:
        Rows with keys ``name``, ``stage``, ``arch``, ``replay_capacity``, ``replay_size``,
        ``replay_mb``, ``checkpoint_mb``, ``params``, ``samples``, ``updates``, ``batch``,
        ``rss_built_mb``, ``rss_filled_mb``, ``peak_loop_mb``, ``rss_rows_mb``, ``rss_end_mb``,
        ``checkpoints_written``, ``peak_rss_mb`` (the training process), ``env_processes``,
        ``env_worker_peak_mb`` (the largest env worker's peak, read at each metrics row),
        ``total_peak_mb`` (the process plus every worker at that peak: an upper bound),
        ``target_mb``, ``ok`` (total under target) and ``wall_s``.
    """
    if fill < 0 or steps < 1:
        raise MelaError(f"fill ({fill}) must be >= 0 and steps ({steps}) >= 1")
    cases = [("stage 1 pretrain", "pretrain", pretrain_preset)]
    if include_cotrain:
        cases.append((f"stage 2 cotrain, {experts} experts", "cotrain", cotrain_preset))
    rows = []
    for name, kind, preset in cases:
        kwargs = {
            "kind": kind,
            "preset": preset,
            "overrides": list(overrides or []),
            "fill": fill,
            "steps": steps,
            "experts": experts,
            "checkpoints": checkpoints,
        }
        if progress is not None:
            progress(f"{name}: starting")
        out = run_isolated(__name__, "memory_run", kwargs, progress, f"{name}: ")
        peak = out.pop("peak_rss_mb")
        out.pop("peak_at_end_mb", None)
        target = TARGETS_MB[kind]
        total = peak + out["env_processes"] * out["env_worker_peak_mb"]
        rows.append(
            {
                "name": name,
                **out,
                "peak_rss_mb": peak,
                "total_peak_mb": total,
                "target_mb": target,
                "ok": total < target,
            }
        )
    return rows
