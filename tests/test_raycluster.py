"""The local Ray that ``mela sweep`` and ``mela eval --backend ray`` start."""

from __future__ import annotations

import os

import pytest


def test_local_ray_workers_run_at_the_callers_priority() -> None:
    """Ray starts its workers at nice 15 by default; a sweep's runs then yield the CPU to
    anything else on the machine. The local Ray of :func:`connected` keeps the caller's."""
    ray = pytest.importorskip("ray", reason="ray not installed: pip install 'mela[cluster]'")
    from melacli.raycluster import connected

    if ray.is_initialized():
        ray.shutdown()

    @ray.remote(num_cpus=1)
    def niceness() -> int:
        return os.nice(0)

    with connected(local_cpus=1) as r:
        assert r.get(niceness.remote()) == os.nice(0)
    assert not ray.is_initialized()
