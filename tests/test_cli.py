"""The ``mela`` command line through typer's CliRunner: smoke tests, a tiny training run, a
headless GIF, and bad inputs (one ``error:`` line per problem, non-zero exit, no traceback)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers_train import TINY, copy_run, shared_run
from typer.testing import CliRunner

from melacli import __version__
from melacli.cli.app import app
from melacli.config import list_presets, preset_description
from melacli.train.runconfig import load_run_config

runner = CliRunner()


@pytest.fixture(autouse=True)
def _wide_console(wide_console: None) -> None:
    """Every test here reads the CLI's tables (see conftest's wide_console)."""


def mela(*args: str | Path) -> tuple[int, str]:
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res.exit_code, res.output


def squash(text: str) -> str:
    """``text`` without whitespace (long paths may wrap)."""
    return "".join(text.split())


def assert_user_error(args: list[str | Path], *needles: str, lines: int | None = 1) -> str:
    """``mela ARGS`` fails with ``error:`` line(s) naming each needle, and no traceback."""
    code, out = mela(*args)
    assert code != 0, out
    assert "Traceback" not in out, out
    errors = [ln for ln in out.splitlines() if ln.strip()]
    assert errors and all(ln.startswith("error: ") for ln in errors), out
    if lines is not None:
        assert len(errors) == lines, out
    for n in needles:
        assert n in out, (n, out)
    return out


# ------------------------------------------------------------------------------------- smoke
def test_help_and_version() -> None:
    code, out = mela("--help")
    assert code == 0
    for cmd in ("pretrain", "cotrain", "presets", "env"):
        assert cmd in out
    code, out = mela("--version")
    assert code == 0 and out.strip() == f"mela {__version__}"
    code, out = mela("pretrain", "--help")
    assert code == 0 and "--resume" in out and "--set" in out


def test_presets_list_and_show() -> None:
    code, out = mela("presets", "list")
    assert code == 0
    for key in ("fall-recovery/paper", "trotting/paper", "cotrain/paper"):
        assert key in out
    code, out = mela("presets", "show", "fall-recovery/paper")
    assert code == 0
    assert "sac.lr" in out and "train.total_samples" in out and "env.task" in out
    code, out = mela("presets", "show", "paper", "--stage", "cotrain", "--set", "experts=4")
    assert code == 0 and "experts" in out and "architecture" in out


@pytest.mark.parametrize("key", sorted(list_presets()))
def test_every_preset_validates(key: str) -> None:
    stage, _ = key.split("/", 1)
    path = list_presets()[key]
    cfg = load_run_config(stage, str(path))
    assert cfg.env.task == ("target-following" if stage == "cotrain" else stage)
    assert preset_description(path), f"{key} has no description"
    code, out = mela("presets", "show", key)
    assert code == 0, out


def test_env_list_shows_the_gymnasium_ids() -> None:
    from melacli.env.tasks import TASKS

    code, out = mela("env", "list")
    assert code == 0
    assert len(TASKS) == 3
    for name, spec in TASKS.items():
        assert name in out and spec.env_id in out
    assert "observation(25floats)" in squash(out)


def test_tiny_pretrain_through_the_cli(tmp_path: Path) -> None:
    run = tmp_path / "run"
    sets = [a for s in [*TINY, "train.total_samples=200"] for a in ("--set", s)]
    code, out = mela("pretrain", "fall-recovery", *sets, "--out", run)
    assert code == 0, out
    assert "finished 200 samples" in out
    assert f"runfolder:{run}" in squash(out)
    assert "samples 100/200" in out  # plain progress lines off a terminal
    for name in ("checkpoint.pt", "policy.pt", "metrics.csv", "meta.json", "config.json"):
        assert (run / name).is_file()
    # a finished run resumes to nothing new
    code, out = mela("pretrain", "fall-recovery", "--resume", run)
    assert code == 0 and "finished 200 samples" in out, out
    # an existing, non-empty --out is refused
    assert_user_error(["pretrain", "fall-recovery", *sets, "--out", run], "--out")


def test_env_watch_writes_a_gif(tmp_path: Path) -> None:
    """In a fresh process: MuJoCo picks its OpenGL backend when first imported, and this test
    process imported it (conftest) before ``ensure_headless_gl`` could choose EGL."""
    import imageio.v3 as iio

    out = tmp_path / "x.gif"
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    if not env.get("DISPLAY"):
        env["MUJOCO_GL"] = "egl"  # what ensure_headless_gl picks without a display
    # (--height 48 is below the command's minimum of 64)
    args = ["env", "watch", "trotting", "--seconds", "0.2", "--out", str(out)]
    args += ["--width", "80", "--height", "64"]
    proc = subprocess.run(
        [sys.executable, "-m", "melacli.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,  # a hang never returns; a loaded machine may take minutes
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "wrote" in proc.stdout and squash(str(out)) in squash(proc.stdout)
    frames = iio.imread(out, index=None)
    assert "trotting: 5 steps" in proc.stdout  # 0.2 s at 25 Hz
    assert frames.shape == (6, 64, 80, 3)  # the reset state, then one frame per step
    assert frames.std() > 0, "blank frames"


# ---------------------------------------------------------------------------------- bad inputs
def test_unknown_stage_preset_and_bad_set() -> None:
    assert_user_error(["pretrain", "walking"], "stage", "walking")
    assert_user_error(["pretrain", "fall-recovery", "--preset", "nope"], "preset", "nope")
    assert_user_error(["pretrain", "fall-recovery", "--set", "sac.nope=1"], "sac.nope")
    assert_user_error(["pretrain", "fall-recovery", "--set", "sac.lr=-1"], "sac.lr")
    assert_user_error(["pretrain", "trotting", "--set", "train.n_envs=0"], "train.n_envs")
    assert_user_error(["pretrain", "fall-recovery", "--set", "foo"], "--set foo")
    assert_user_error(["pretrain", "fall-recovery", "--set", "=1"], "--set =1")
    assert_user_error(
        ["pretrain", "fall-recovery", "--set", "sac.nope=1", "--set", "train.seed=-1"],
        "sac.nope",
        "train.seed",
        lines=2,
    )
    assert_user_error(["cotrain", "--architecture", "big"], "architecture", "'mela' or 'moe'")
    assert_user_error(["cotrain", "--fall-recovery", "/no/such/run"], "--fall-recovery")


def test_presets_show_unknown() -> None:
    assert_user_error(["presets", "show", "fall-recovery/nope"], "preset", "nope")
    assert_user_error(["presets", "show", "nope"], "--stage")
    assert_user_error(["presets", "show", "nope/paper"], "--stage", "nope")


def test_env_watch_bad_inputs(tmp_path: Path) -> None:
    gif = tmp_path / "x.gif"
    assert_user_error(["env", "watch", "trotting", "--actions", "fly", "--out", gif], "--actions")
    assert_user_error(
        ["env", "watch", "trotting", "--actions", tmp_path / "none.npy", "--out", gif],
        "--actions",
        "not found",
    )
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((5, 3)))
    assert_user_error(["env", "watch", "trotting", "--actions", bad, "--out", gif], "(T, 12)")
    assert not gif.exists()


def test_resume_bad_folders(tmp_path: Path) -> None:
    assert_user_error(["pretrain", "fall-recovery", "--resume", tmp_path / "missing"], "--resume")
    assert_user_error(["cotrain", "--resume", tmp_path / "missing"], "--resume")
    fall = shared_run("fall-recovery")
    # a policy file in place of the checkpoint
    wrong = copy_run(fall, tmp_path / "wrong")
    shutil.copy(wrong / "policy.pt", wrong / "checkpoint.pt")
    assert_user_error(
        ["pretrain", "fall-recovery", "--resume", wrong], "--resume", "not a mela checkpoint"
    )
    # a corrupted checkpoint
    bad = copy_run(fall, tmp_path / "bad")
    (bad / "checkpoint.pt").write_bytes(b"garbage" * 10)
    assert_user_error(["pretrain", "fall-recovery", "--resume", bad], "--resume", "corrupted")
    # a truncated checkpoint
    cut = copy_run(fall, tmp_path / "cut")
    data = (cut / "checkpoint.pt").read_bytes()
    (cut / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    assert_user_error(["pretrain", "fall-recovery", "--resume", cut], "--resume", "corrupted")


def test_cotrain_bad_stage1_runs(tmp_path: Path) -> None:
    fall = shared_run("fall-recovery")
    trot = shared_run("trotting", "train.total_samples=200")
    assert_user_error(
        ["cotrain", "--fall-recovery", tmp_path / "missing", "--trotting", trot],
        "--fall-recovery",
        "missing",
    )
    assert_user_error(
        ["cotrain", "--fall-recovery", fall, "--trotting", tmp_path / "no"], "--trotting"
    )
    # the trotting run given as the fall-recovery expert
    assert_user_error(
        ["cotrain", "--fall-recovery", trot, "--trotting", trot], "--fall-recovery", "'trotting'"
    )
    assert_user_error(
        ["cotrain", "--fall-recovery", fall, "--trotting", trot, "--experts", "3"], "experts", "3"
    )
    # corrupted policy files
    cut = tmp_path / "cut.pt"
    data = (fall / "policy.pt").read_bytes()
    cut.write_bytes(data[: len(data) // 3])
    assert_user_error(
        ["cotrain", "--fall-recovery", cut, "--trotting", trot], "--fall-recovery", "corrupted"
    )
    junk = copy_run(trot, tmp_path / "junk")
    (junk / "policy.pt").write_bytes(b"\x00not a torch file")
    assert_user_error(
        ["cotrain", "--fall-recovery", fall, "--trotting", junk], "--trotting", "corrupted"
    )
    # a checkpoint where a policy is expected
    ck = tmp_path / "ck.pt"
    shutil.copy(fall / "checkpoint.pt", ck)
    assert_user_error(
        ["cotrain", "--fall-recovery", ck, "--trotting", trot], "--fall-recovery", "mela"
    )
    # a run folder without policy.pt
    empty = tmp_path / "empty"
    empty.mkdir()
    assert_user_error(
        ["cotrain", "--fall-recovery", fall, "--trotting", empty], "--trotting", "policy.pt"
    )
