"""Smoke tests of ``mela bench train`` / ``mela bench memory``: tiny runs, finite figures, no
timing assertions (each configuration runs in a fresh subprocess)."""

from __future__ import annotations

import math
from typing import Any

import pytest

from melacli.errors import MelaError

TINY = [
    "sac.actor_hidden=[32,32]",
    "sac.critic_hidden=[32,32]",
    "sac.gate_hidden=[16,16]",
    "sac.batch_size=64",
    "env.episode_s=1.0",
]


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def test_bench_train_mela_rows() -> None:
    from melacli.bench.train import bench_train

    lines: list[str] = []
    rows = bench_train(
        samples=600, warmup=200, overrides=TINY, include_sb3=False, progress=lines.append
    )
    assert [r["name"] for r in rows] == ["mela (fast)", "mela (plain)"]
    for r in rows:
        assert r["samples"] == 600
        assert r["timed_samples"] == 400
        for k in ("samples_per_s", "sample_updates_per_sample", "peak_rss_mb", "wall_s", "cpu"):
            assert _finite(r[k]) and r[k] > 0, (r["name"], k, r[k])
        assert r["ratio"] is None  # no SB3 row to divide by
    plain = rows[1]
    # CPU per step, split between this process and the env worker (fast: one worker process)
    assert _finite(rows[0]["main_cpu_ms_per_step"]) and rows[0]["main_cpu_ms_per_step"] > 0
    assert _finite(rows[0]["worker_cpu_ms_per_step"]) and rows[0]["worker_cpu_ms_per_step"] > 0
    assert plain["worker_cpu_ms_per_step"] is None  # no worker process
    assert "fp32, batch 128, UTD 1, 1 env(s)" in plain["settings"]
    assert "overlap off" in plain["settings"]
    # one update per post-warm-up sample, batch 128
    assert plain["sample_updates_per_sample"] == pytest.approx(128, rel=0.02)
    assert lines and any("samples" in m for m in lines)


def test_bench_train_sb3_row() -> None:
    pytest.importorskip("stable_baselines3")
    from melacli.bench.isolated import run_isolated

    out = run_isolated(
        "melacli.bench.train",
        "sb3_run",
        {
            "stage": "fall-recovery",
            "preset": "quick",
            "overrides": TINY,
            "samples": 400,
            "warmup": 200,
            "sb3_threads": 1,
        },
    )
    assert "torch 1 thread(s)" in out["settings"]
    assert out["samples"] == 400
    assert out["timed_samples"] == 200
    for k in ("samples_per_s", "peak_rss_mb", "wall_s"):
        assert _finite(out[k]) and out[k] > 0
    assert out["sample_updates_per_sample"] == pytest.approx(256, rel=0.02)


def test_bench_train_ratio_and_rows(monkeypatch: pytest.MonkeyPatch) -> None:
    """Row assembly without subprocesses: medians, max RSS, ratios against SB3."""
    import melacli.bench.train as bt

    speeds = {"mela (fast)": [1000.0, 1200.0, 1100.0], "mela (plain)": [200.0] * 3}
    speeds["sb3 SAC"] = [100.0, 110.0, 90.0]
    calls: list[str] = []
    sb3_kwargs: list[dict[str, Any]] = []

    def fake(module: str, fn: str, kwargs: dict[str, Any], progress: Any, label: str) -> dict:
        name = label.split("] ")[1].rstrip(": ")
        calls.append(name)
        if fn == "sb3_run":
            sb3_kwargs.append(kwargs)
        k = sum(c == name for c in calls) - 1
        return {
            "samples": kwargs["samples"],
            "timed_samples": kwargs["samples"] - kwargs["warmup"],
            "samples_per_s": speeds[name][k],
            "cpu": 1.5,
            "updates": 10,
            "sample_updates_per_sample": 128.0,
            "wall_s": 3.0,
            "settings": fn,
            "peak_rss_mb": 400.0 + k,
        }

    monkeypatch.setattr(bt, "run_isolated", fake)
    monkeypatch.setattr(bt, "sb3_available", lambda: True)
    rows = bt.bench_train(samples=1000, warmup=100, repeats=3, sb3_threads=2)
    assert [k["sb3_threads"] for k in sb3_kwargs] == [2, 2, 2]
    assert calls[:3] == ["mela (fast)", "mela (plain)", "sb3 SAC"]  # interleaved rounds
    by = {r["name"]: r for r in rows}
    assert by["mela (fast)"]["samples_per_s"] == 1100.0
    assert by["mela (fast)"]["ratio"] == pytest.approx(11.0)
    assert by["mela (plain)"]["ratio"] == pytest.approx(2.0)
    assert by["sb3 SAC"]["ratio"] == 1.0
    assert by["mela (fast)"]["peak_rss_mb"] == 402.0
    assert by["mela (fast)"]["runs"] == speeds["mela (fast)"]


def test_bench_train_reference_env_row(monkeypatch: pytest.MonkeyPatch) -> None:
    """--reference-env adds the preset with the env chain before the batch path (its
    overrides reach the run) and the before/after ratio on the preset's row."""
    import melacli.bench.train as bt

    speeds = {"mela (fast)": 1300.0, "mela (fast, reference env)": 1000.0, "mela (plain)": 200.0}
    seen: dict[str, list[str]] = {}

    def fake(module: str, fn: str, kwargs: dict[str, Any], progress: Any, label: str) -> dict:
        name = label.split("] ")[1].rstrip(": ")
        seen[name] = kwargs["overrides"]
        return {
            "samples": kwargs["samples"],
            "timed_samples": kwargs["samples"] - kwargs["warmup"],
            "samples_per_s": speeds[name],
            "cpu": 1.5,
            "updates": 10,
            "sample_updates_per_sample": 25.6,
            "wall_s": 3.0,
            "settings": fn,
            "peak_rss_mb": 400.0,
        }

    monkeypatch.setattr(bt, "run_isolated", fake)
    rows = bt.bench_train(samples=1000, warmup=100, include_sb3=False, reference_env=True)
    assert [r["name"] for r in rows] == list(speeds)
    assert seen["mela (fast, reference env)"][-2:] == bt.REFERENCE_ENV
    assert not set(bt.REFERENCE_ENV) & set(seen["mela (fast)"])
    assert rows[0]["ratio_to_reference_env"] == pytest.approx(1.3)
    # the overrides are real settings of the loop
    cfg = bt.resolve_config("fall-recovery", "fast", bt.REFERENCE_ENV, 1000, 100)
    assert (cfg.train.env_path, cfg.train.env_ipc) == ("reference", "pipe")
    assert "reference env path, pipe IPC" in bt._settings(cfg)


def test_bench_train_without_sb3_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    import melacli.bench.train as bt

    monkeypatch.setattr(bt, "sb3_available", lambda: False)
    with pytest.raises(MelaError, match=r"pip install 'mela\[bench\]'"):
        bt.bench_train(samples=600, warmup=200)
    with pytest.raises(MelaError, match="warmup"):
        bt.bench_train(samples=100, warmup=200, include_sb3=False)
    with pytest.raises(MelaError, match="sb3_threads"):
        bt.bench_train(samples=600, warmup=200, include_sb3=False, sb3_threads=0)


def test_bench_memory_small() -> None:
    from melacli.bench.memory import bench_memory

    rows = bench_memory(fill=3000, steps=64, overrides=[*TINY, "train.env_processes=1"])
    assert [r["stage"] for r in rows] == ["fall-recovery", "cotrain"]
    for r in rows:
        assert r["replay_size"] == r["replay_capacity"] == 3064
        assert r["updates"] > 0
        for k in ("rss_built_mb", "rss_filled_mb", "peak_loop_mb", "peak_rss_mb"):
            assert _finite(r[k]) and r[k] > 0
        assert r["peak_rss_mb"] >= r["peak_loop_mb"]
        assert r["checkpoints_written"] >= 2  # one in the loop, one at the end
        assert len(r["rss_rows_mb"]) >= 2
        # the env worker's memory counts: it is a process of its own (mujoco, numpy)
        assert r["env_processes"] == 1 and r["env_worker_peak_mb"] > 20
        assert r["total_peak_mb"] == pytest.approx(r["peak_rss_mb"] + r["env_worker_peak_mb"])
        assert r["ok"] is (r["total_peak_mb"] < r["target_mb"])
    assert rows[1]["arch"] == "mela, 8 experts"


def test_cli_bench_memory(tmp_path: Any) -> None:
    """The commands register on a bench sub-app and write JSON rows."""
    import json

    import typer
    from typer.testing import CliRunner

    from melacli.cli.bench import register

    app = typer.Typer()
    bench = typer.Typer()
    app.add_typer(bench, name="bench")
    register(bench)
    out = tmp_path / "memory.json"
    args = ["bench", "memory", "--fill", "2000", "--steps", "32", "--no-cotrain", "--out"]
    sets = [x for o in TINY for x in ("--set", o)]
    res = CliRunner().invoke(app, [*args, str(out), *sets])
    assert res.exit_code == 0, res.output
    data = json.loads(out.read_text())
    assert data["bench"] == "memory" and len(data["rows"]) == 1
    res = CliRunner().invoke(app, ["bench", "train", "--samples", "100", "--warmup", "200"])
    assert res.exit_code == 2
    assert "warmup" in res.output
