"""What a training run needs from its process: a divergence error, a memory check before the
replay is allocated, interrupt flags, the peak resident memory, and the result it returns."""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from melacli.errors import MelaError


class Diverged(MelaError):
    """A SAC update produced a non-finite loss: the run stops without saving (exit code 1)."""

    def __init__(self, message: str) -> None:
        super().__init__(message, exit_code=1)


REPLAY_BYTES_PER_SAMPLE = 4 * (2 * 25 + 12 + 2)
"""float32 obs, next obs, action, reward and done of one transition."""


def check_replay_memory(capacity: int) -> None:
    """A one-line error when the replay buffer cannot fit in this machine's memory."""
    need = capacity * REPLAY_BYTES_PER_SAMPLE
    try:
        have = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return
    if need > 0.8 * have:
        raise MelaError(
            f"sac.buffer_size: {capacity} transitions need {need / 2**30:.1f} GiB, more than "
            f"this machine's memory allows ({have / 2**30:.1f} GiB); lower sac.buffer_size"
        )


@dataclass
class TrainResult:
    """What a finished or interrupted run reports."""

    run_dir: Path
    samples: int
    interrupted: bool
    wall_s: float
    last_eval: dict[str, float]


@contextlib.contextmanager
def stop_on_signals() -> Iterator[dict[str, bool]]:
    """Yield a flag dict set to stop=True on SIGINT/SIGTERM; restores the old handlers."""
    flag = {"stop": False}

    def handler(signum: int, frame: Any) -> None:
        flag["stop"] = True

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            old[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield flag
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MiB; Linux reports KiB, macOS bytes)."""
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024
