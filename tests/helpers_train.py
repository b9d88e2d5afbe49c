"""Tiny training configurations and cached tiny runs shared by test_train.py and test_cli.py.

A tiny run collects a few hundred samples with small networks (about 2-5 s on one core). Runs
that several tests only read are built once per test session by :func:`shared_run` in a
temporary folder removed at exit; tests that modify a run copy it first (:func:`copy_run`).
"""

from __future__ import annotations

import atexit
import shutil
import signal
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

TINY = [
    "train.total_samples=400",
    "sac.warmup=100",
    "sac.batch_size=32",
    "train.n_envs=2",
    "train.n_threads=1",
    "train.env_processes=0",
    "train.torch_threads=1",
    "train.eval_every=200",
    "train.eval_episodes=1",
    "train.log_every=100",
    "train.checkpoint_every=200",
    "sac.buffer_size=1000",
    "env.episode_s=1.0",
    "sac.actor_hidden=[32,32]",
    "sac.critic_hidden=[32,32]",
    "sac.gate_hidden=[16,16]",
]
"""``--set`` overrides of a tiny run (later overrides win, so callers may append their own)."""


def tiny_cfg(stage: str, *extra: str) -> Any:
    """A validated tiny config of ``stage`` (fall-recovery | trotting | cotrain)."""
    from melacli.train.runconfig import load_run_config

    return load_run_config(stage, "paper", [*TINY, *extra])


def train_tiny(
    stage: str, out: Path, *extra: str, report: Callable[[dict[str, Any]], None] | None = None
) -> Any:
    """Pretrain a tiny ``stage`` expert into the new folder ``out``; returns the TrainResult."""
    from melacli.train.stages import pretrain

    return pretrain(stage, tiny_cfg(stage, *extra), out.parent, out, report=report)


def interrupt_at(samples: int) -> Callable[[dict[str, Any]], None]:
    """A reporter that raises SIGINT (as Ctrl-C would) once a row at ``samples`` is logged."""

    def report(row: dict[str, Any]) -> None:
        if row["samples"] == samples:
            signal.raise_signal(signal.SIGINT)

    return report


_ROOT: Path | None = None
_RUNS: dict[str, tuple[Path, Any]] = {}


def _root() -> Path:
    global _ROOT
    if _ROOT is None:
        _ROOT = Path(tempfile.mkdtemp(prefix="mela-test-runs-"))
        atexit.register(shutil.rmtree, _ROOT, True)
    return _ROOT


def _shared(stage: str, extra: tuple[str, ...]) -> tuple[Path, Any]:
    key = "|".join((stage, *extra))
    if key not in _RUNS:
        import melacli.train.stages as runner

        made: list[Any] = []

        class Recording(runner.Trainer):  # type: ignore[name-defined]
            def __init__(self, *args: Any, **kwargs: Any) -> None:
                super().__init__(*args, **kwargs)
                made.append(self)

        before = torch.get_num_threads()
        original = runner.Trainer
        runner.Trainer = Recording  # type: ignore[misc]
        try:
            out = _root() / f"{stage}-{len(_RUNS)}"
            train_tiny(stage, out, *extra)
        finally:
            runner.Trainer = original  # type: ignore[misc]
            torch.set_num_threads(before)
        _RUNS[key] = (out, made[0])
    return _RUNS[key]


def shared_run(stage: str, *extra: str) -> Path:
    """A finished tiny run of ``stage`` (with ``extra`` overrides), trained once per session.

    Treat it as read-only; :func:`copy_run` it to change anything.
    """
    return _shared(stage, extra)[0]


def shared_trainer(stage: str, *extra: str) -> Any:
    """The (finished) :class:`~melacli.train.trainer.Trainer` that made
    ``shared_run(stage, *extra)``."""
    return _shared(stage, extra)[1]


def copy_run(run: Path, dst: Path) -> Path:
    """A writable copy of a run folder."""
    shutil.copytree(run, dst)
    return dst


def assert_same_state(a: dict[str, Any], b: dict[str, Any]) -> None:
    """Two tensor state dicts have the same keys and bitwise-equal values."""
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k].cpu().numpy(), b[k].cpu().numpy(), err_msg=k)
