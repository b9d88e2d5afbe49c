"""Whole-loop training speed: mela's ``pretrain`` loop against Stable-Baselines3's SAC.

Every configuration trains on the same mela environment (``LocomotionEnv`` of ``stage``'s task,
the preset's env settings) with the same network sizes for the same number of samples, each in
a fresh Python subprocess, so imports, allocator state and peak resident memory are its own.
Rows (see :func:`bench_train`):

- ``mela (<preset>)``: :class:`melacli.train.trainer.Trainer` exactly as ``mela pretrain`` runs
  it with the preset (default ``fast``: bf16 autocast, batch 256, one update per 10 samples, 10 envs
  in one worker process, updates overlapping env stepping in a learner thread);
- ``mela (<preset>, reference env)`` (``reference_env=True``): the preset's loop with the env
  chain as it was before the batch path: each env's own ``LocomotionEnv.step`` and the worker's
  answer pickled through a pipe (``train.env_path=reference``, ``train.env_ipc=pipe``), for a
  before/after ratio in one run;
- ``mela (plain)``: the same loop with the paper's plain settings: fp32, batch 128, one update
  per sample, one env, no overlap;
- ``sb3 SAC``: ``stable_baselines3.SAC`` (optional dependency ``mela[bench]``) with the same
  hidden sizes, batch 256, ``train_freq=1``, ``gradient_steps=1``, one env, and torch's default
  number of intra-op threads (all cores; ``sb3_threads`` sets another). It is a one-process
  loop, so a second thread is free for it: 15-20 % faster than one thread on the 2-core
  development machine.

``samples_per_s`` is environment samples per wall second after the warm-up (random actions, no
updates): from the metrics row at the warm-up to the last row, less the time of the final
evaluation, which every mela run ends with (one episode here). ``ratio`` divides by SB3's
figure. ``sample_updates_per_sample`` is updates x batch per post-warm-up sample (the reuse of
each sample; the paper's setting is 128). ``main_cpu_ms_per_step`` and
``worker_cpu_ms_per_step`` are the CPU milliseconds per policy step of the batch spent by the
training process (learner thread included) and by its env worker processes: on a machine
shared with other work, where wall-clock rates follow the other work's load, they still show
what a change costs. ``peak_rss_mb`` is the child process's peak resident
memory (whole run). Medians over ``repeats`` rounds (configurations interleaved).
"""

from __future__ import annotations

import importlib
import importlib.util
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from melacli.bench.isolated import Progress, run_isolated
from melacli.errors import MelaError

PLAIN = [
    "sac.autocast_bf16=false",
    "sac.batch_size=128",
    "sac.updates_per_step=1.0",
    "train.n_envs=1",
    "train.n_threads=1",
    "train.overlap=false",
    "train.env_processes=0",
]
"""``--set`` overrides of the paper's plain loop (applied after the preset and user overrides)."""

REFERENCE_ENV = ["train.env_path=reference", "train.env_ipc=pipe"]
"""``--set`` overrides of the env chain before the batch path (per-env steps, pickled IPC)."""

SB3_BATCH = 256
SB3_HINT = "stable-baselines3 is not installed: pip install 'mela[bench]' (or skip it: --no-sb3)"


# ----------------------------------------------------------------------------------- children
def _bench_overrides(samples: int, warmup: int) -> list[str]:
    """Run length, warm-up, one metrics row per warm-up span, no evaluation or checkpoint
    before the end (the loop always evaluates once and saves at the end)."""
    never = samples + 1
    return [
        f"train.total_samples={samples}",
        f"sac.warmup={warmup}",
        f"train.log_every={warmup if warmup > 0 else samples}",
        f"train.eval_every={never}",
        f"train.checkpoint_every={never}",
        "train.eval_episodes=1",
    ]


def resolve_config(
    stage: str, preset: str | None, overrides: list[str], samples: int, warmup: int
) -> Any:
    """The validated PretrainConfig of a bench run (preset <- overrides <- bench settings)."""
    from melacli.train.runconfig import PretrainConfig, load_run_config

    if stage == "cotrain":
        raise MelaError("stage: bench train times stage 1 (fall-recovery or trotting)")
    cfg = load_run_config(stage, preset, [*overrides, *_bench_overrides(samples, warmup)])
    assert isinstance(cfg, PretrainConfig)
    return cfg


def mela_run(
    stage: str,
    preset: str | None,
    overrides: list[str],
    samples: int,
    warmup: int,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """One ``pretrain`` run (in this process) -> timing figures; see :func:`bench_train`."""
    import melacli.train.trainer as trainer_mod
    from melacli.train.stages import pretrain

    cfg = resolve_config(stage, preset, overrides, samples, warmup)
    # the loop ends with one evaluation (before its last metrics row): time it to exclude it
    eval_s = [0.0]
    original = trainer_mod.evaluate

    def timed_evaluate(*args: Any, **kwargs: Any) -> dict[str, float]:
        t = time.perf_counter()
        try:
            return original(*args, **kwargs)
        finally:
            eval_s[0] += time.perf_counter() - t

    marks: list[tuple[int, float, float, float, int, float]] = []

    def report(row: dict[str, Any]) -> None:
        marks.append(
            (
                row["samples"],
                time.perf_counter(),
                _cpu_seconds(),
                eval_s[0],
                row["updates"],
                time.process_time(),
            )
        )
        if progress is not None:
            progress(f"{row['samples']:,}/{samples:,} samples, {row['samples_per_s']:,.0f}/s")

    trainer_mod.evaluate = timed_evaluate
    try:
        with tempfile.TemporaryDirectory(prefix="mela-bench-train-") as tmp:
            t0, c0 = time.perf_counter(), _cpu_seconds()
            marks.append((0, t0, c0, 0.0, 0, time.process_time()))
            result = pretrain(stage, cfg, Path(tmp), Path(tmp) / "run", report=report)
            wall = time.perf_counter() - t0
    finally:
        trainer_mod.evaluate = original
    start = next((m for m in marks if m[0] >= warmup), marks[0])
    end = marks[-1]
    span = (end[1] - start[1]) - (end[3] - start[3])
    n = end[0] - start[0]
    updates = end[4] - start[4]
    steps = n / cfg.train.n_envs
    # CPU per policy step of the batch: this process (learner, acting, replay, IPC) and the env
    # workers; on a shared machine these move less than wall-clock rates (the final evaluation,
    # which runs in this process, is left out of both)
    main_cpu = (end[5] - start[5]) - (end[3] - start[3])
    worker_cpu = (end[2] - start[2]) - (end[5] - start[5])
    return {
        "main_cpu_ms_per_step": 1e3 * main_cpu / steps if steps else None,
        "worker_cpu_ms_per_step": 1e3 * worker_cpu / steps if cfg.train.env_processes else None,
        "samples": result.samples,
        "timed_samples": n,
        "samples_per_s": n / span if span > 0 else None,
        "cpu": (end[2] - start[2]) / (end[1] - start[1]) if end[1] > start[1] else None,
        "updates": updates,
        "batch": cfg.sac.batch_size,
        "sample_updates_per_sample": updates * cfg.sac.batch_size / n if n else None,
        "eval_s": eval_s[0],
        "wall_s": wall,
        "settings": _settings(cfg),
    }


def _median_of(runs: list[dict[str, Any]], key: str) -> float | None:
    """Median of ``key`` over the runs that have it (None if none do)."""
    values = [x[key] for x in runs if x.get(key) is not None]
    return statistics.median(values) if values else None


def _settings(cfg: Any) -> str:
    s, t = cfg.sac, cfg.train
    dtype = "bf16" if s.autocast_bf16 else "fp32"
    where = (
        f"in {t.env_processes} process(es)" if t.env_processes else f"on {t.n_threads} thread(s)"
    )
    ipc = f", {t.env_ipc} IPC" if t.env_processes else ""
    return (
        f"{dtype}, batch {s.batch_size}, UTD {s.updates_per_step:g}, {t.n_envs} env(s) {where}, "
        f"{t.env_path} env path{ipc}, overlap {'on' if t.overlap else 'off'}, "
        f"torch {t.torch_threads} thread(s)"
    )


def _cpu_seconds() -> float:
    """CPU seconds of this process and its live child processes (the env workers; Linux
    /proc, other systems count this process only)."""
    import multiprocessing
    import os

    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for child in multiprocessing.active_children():
        try:
            fields = Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(fields[11]) + int(fields[12])) / tick  # utime + stime
        except (OSError, IndexError, ValueError):
            pass
    return total


def sb3_run(
    stage: str,
    preset: str | None,
    overrides: list[str],
    samples: int,
    warmup: int,
    sb3_threads: int | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Stable-Baselines3 SAC on mela's env with the preset's env and network sizes; torch
    intra-op threads ``sb3_threads`` (None: torch's default, taken before anything sets it)."""
    import torch

    threads = sb3_threads if sb3_threads is not None else torch.get_num_threads()

    try:
        from stable_baselines3 import SAC as SB3SAC
        from stable_baselines3.common.callbacks import BaseCallback
    except ImportError:
        raise MelaError(SB3_HINT) from None

    from melacli.env.locomotion import LocomotionEnv

    cfg = resolve_config(stage, preset, overrides, samples, warmup)
    s = cfg.sac
    torch.set_num_threads(threads)
    every = max(samples // 20, 1)

    class Timer(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.start: tuple[int, float, float, int] | None = None
            self.end: tuple[int, float, float, int] | None = None

        def _mark(self) -> tuple[int, float, float, int]:
            return (
                self.num_timesteps,
                time.perf_counter(),
                time.process_time(),
                int(self.model._n_updates),
            )

        def _on_step(self) -> bool:
            # called after each env step; the updates of step k run after it (k > warmup)
            if self.start is None and self.num_timesteps >= warmup:
                self.start = self._mark()
            if progress is not None and self.num_timesteps % every == 0:
                progress(f"{self.num_timesteps:,}/{samples:,} samples")
            return True

        def _on_training_end(self) -> None:
            self.end = self._mark()

    env = LocomotionEnv(cfg.env.task, cfg.env)
    t0 = time.perf_counter()
    model = SB3SAC(
        "MlpPolicy",
        env,
        learning_rate=s.lr,
        buffer_size=samples,
        learning_starts=warmup,
        batch_size=SB3_BATCH,
        tau=s.tau,
        gamma=s.gamma,
        train_freq=1,
        gradient_steps=1,
        policy_kwargs={"net_arch": {"pi": list(s.actor_hidden), "qf": list(s.critic_hidden)}},
        device="cpu",
        seed=cfg.train.seed,
        verbose=0,
    )
    torch.set_num_threads(threads)
    timer = Timer()
    model.learn(total_timesteps=samples, callback=timer, progress_bar=False)
    wall = time.perf_counter() - t0
    env.close()
    assert timer.start is not None and timer.end is not None
    n = timer.end[0] - timer.start[0]
    span = timer.end[1] - timer.start[1]
    updates = timer.end[3] - timer.start[3]
    import stable_baselines3

    return {
        "samples": int(model.num_timesteps),
        "timed_samples": n,
        "samples_per_s": n / span if span > 0 else None,
        "cpu": (timer.end[2] - timer.start[2]) / span if span > 0 else None,
        "updates": updates,
        "batch": SB3_BATCH,
        "sample_updates_per_sample": updates * SB3_BATCH / n if n else None,
        "eval_s": 0.0,
        "wall_s": wall,
        "settings": (
            f"stable-baselines3 {stable_baselines3.__version__}, fp32, batch {SB3_BATCH}, "
            f"UTD 1, 1 env, torch {torch.get_num_threads()} thread(s)"
        ),
    }


# ----------------------------------------------------------------------------------- the bench
def sb3_available() -> bool:
    return importlib.util.find_spec("stable_baselines3") is not None


def bench_train(
    samples: int = 20_000,
    warmup: int = 2_000,
    stage: str = "fall-recovery",
    preset: str | None = "fast",
    overrides: list[str] | None = None,
    repeats: int = 1,
    include_sb3: bool = True,
    sb3_threads: int | None = None,
    progress: Progress | None = None,
    reference_env: bool = False,
    include_plain: bool = True,
) -> list[dict[str, Any]]:
    """Train each configuration for ``samples`` samples (``warmup`` of them random) in a fresh
    subprocess, ``repeats`` rounds; return one row per configuration.

    Args:
        samples: environment samples per run (all configurations).
        warmup: random-action samples before the first update (SB3: ``learning_starts``).
        stage: fall-recovery or trotting (the env and the preset's stage).
        preset: the preset of the fast mela row (also the base of the plain row and of SB3's
            env settings, network sizes and torch threads).
        overrides: ``--set`` overrides applied to every configuration (e.g. smaller networks).
        repeats: interleaved rounds; medians reported, every round in ``runs``.
        include_sb3: also time Stable-Baselines3 (raises MelaError when it is not installed).
        sb3_threads: torch intra-op threads of the SB3 run; None = torch's default (all
            cores), the fair setting for a one-process loop.
        progress: called with status lines.
        reference_env: also time the preset with the env chain before the batch path (see
            the module docstring); the preset's row then gets ``ratio_to_reference_env``.
        include_plain: also time the paper's plain loop (the slowest row by far).

    Returns:
        Rows with keys ``name``, ``settings``, ``samples``, ``timed_samples`` (post-warm-up),
        ``samples_per_s`` (median), ``ratio`` (vs SB3; None without it),
        ``sample_updates_per_sample``, ``updates``, ``cpu`` (CPU seconds of the process and
        its env workers per wall second after warm-up),
        ``peak_rss_mb`` (max over rounds), ``wall_s`` (median whole run incl. start-up and the
        final evaluation and save), ``target`` and ``runs`` (every round's samples/s).
    """
    if samples < 1:
        raise MelaError(f"samples: {samples} must be at least 1")
    if not 0 <= warmup < samples:
        raise MelaError(f"warmup: {warmup} must be in [0, samples={samples})")
    if repeats < 1:
        raise MelaError(f"repeats: {repeats} must be at least 1")
    if sb3_threads is not None and sb3_threads < 1:
        raise MelaError(f"sb3_threads: {sb3_threads} must be at least 1 (or omitted)")
    if include_sb3 and not sb3_available():
        raise MelaError(SB3_HINT)
    extra = list(overrides or [])
    # validate every configuration here, so a bad --set fails before any subprocess starts
    resolve_config(stage, preset, extra, samples, warmup)
    resolve_config(stage, preset, [*extra, *PLAIN], samples, warmup)
    me = __name__
    fast_name = f"mela ({preset or 'defaults'})"
    ref_name = f"mela ({preset or 'defaults'}, reference env)"
    configs: list[tuple[str, str, dict[str, Any]]] = [
        (fast_name, "mela_run", {"overrides": extra}),
    ]
    if reference_env:
        configs.append((ref_name, "mela_run", {"overrides": [*extra, *REFERENCE_ENV]}))
    if include_plain:
        configs.append(("mela (plain)", "mela_run", {"overrides": [*extra, *PLAIN]}))
    if include_sb3:
        configs.append(("sb3 SAC", "sb3_run", {"overrides": extra, "sb3_threads": sb3_threads}))
    results: dict[str, list[dict[str, Any]]] = {name: [] for name, _, _ in configs}
    for r in range(repeats):
        for name, fn, kw in configs:
            label = f"[{r + 1}/{repeats}] {name}: "
            if progress is not None:
                progress(f"{label}starting")
            kwargs = {"stage": stage, "preset": preset, "samples": samples, "warmup": warmup, **kw}
            results[name].append(run_isolated(me, fn, kwargs, progress, label))
    rows: list[dict[str, Any]] = []
    for name, _, _ in configs:
        runs = results[name]
        sps = [x["samples_per_s"] for x in runs if x["samples_per_s"] is not None]
        last = runs[-1]
        rows.append(
            {
                "name": name,
                "settings": last["settings"],
                "samples": last["samples"],
                "timed_samples": last["timed_samples"],
                "samples_per_s": statistics.median(sps) if sps else None,
                "ratio": None,
                "sample_updates_per_sample": last["sample_updates_per_sample"],
                "updates": last["updates"],
                "cpu": statistics.median(x["cpu"] for x in runs if x["cpu"] is not None)
                if any(x["cpu"] is not None for x in runs)
                else None,
                "peak_rss_mb": max(x["peak_rss_mb"] for x in runs),
                "main_cpu_ms_per_step": _median_of(runs, "main_cpu_ms_per_step"),
                "worker_cpu_ms_per_step": _median_of(runs, "worker_cpu_ms_per_step"),
                "wall_s": statistics.median(x["wall_s"] for x in runs),
                "target": "",
                "runs": sps,
            }
        )
    ref = next((row for row in rows if row["name"] == ref_name), None)
    if ref is not None and ref["samples_per_s"]:
        fast = rows[0]
        if fast["samples_per_s"] is not None:
            fast["ratio_to_reference_env"] = fast["samples_per_s"] / ref["samples_per_s"]
            fast["target"] = ">= 1.25x reference env"
    sb3 = next((row for row in rows if row["name"] == "sb3 SAC"), None)
    if sb3 is not None and sb3["samples_per_s"]:
        for row in rows:
            if row["samples_per_s"] is not None:
                row["ratio"] = row["samples_per_s"] / sb3["samples_per_s"]
        rows[0]["target"] = ", ".join(t for t in (rows[0]["target"], ">= 10x sb3") if t)
    return rows
