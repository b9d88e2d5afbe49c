"""Fault injection (issue 19): bad input, kills, signals, full disks, damaged and planted files.

Every bad input gives exit code 2 and one ``error:`` line, no traceback; a kill -9 anywhere in a
tiny run (inside a checkpoint write too), Ctrl-C or SIGTERM between any two steps, then
``--resume``, ends bitwise where the uninterrupted run does; a write that fails (``ulimit -f``)
exits 1 with one line and leaves the previous files and no temporary file; a checkpoint whose
pickle would run code is refused without running it. Subprocess tests start ``python`` with
the tiny config of ``helpers_train``.
"""

from __future__ import annotations

import json
import os
import random
import resource
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from helpers_train import TINY, assert_same_state, copy_run, shared_run, train_tiny
from typer.testing import CliRunner

from melacli.checkpoint import RunLock, load_checkpoint, load_policy
from melacli.cli.app import app
from melacli.errors import EXIT_BAD_INPUT, EXIT_FAILURE, EXIT_INTERRUPTED, MelaError

TESTS = Path(__file__).parent
RESUME = ("env.episode_s=0.84", "sac.warmup=250")  # as test_train: stops fall mid-episode
SETS = [a for s in TINY for a in ("--set", s)]


@pytest.fixture(autouse=True)
def _wide_console(wide_console: None) -> None:
    """Every test here reads the CLI's tables (see conftest's wide_console)."""


def mela(*args: Any) -> tuple[int, str]:
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    return res.exit_code, res.output


def assert_one_line_error(code: int, out: str, *needles: str, rc: int = EXIT_BAD_INPUT) -> None:
    assert code == rc, out
    assert "Traceback" not in out, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), out
    for n in needles:
        assert n in "".join(out.split()), (n, out)


# ------------------------------------------------------------------------- bad-input corpus
BAD_TRAIN = [
    ("sac.actor_hidden=[0]", "sac.actor_hidden.0"),
    ("sac.actor_hidden=[-5]", "sac.actor_hidden.0"),
    ("sac.buffer_size=10000000000", "sac.buffer_size"),
    ("sac.target_entropy=nan", "sac.target_entropy:nanisnotafinitenumber"),
    ("sac.smoothing_coef=inf", "sac.smoothing_coef"),
    ("env.reward.base_pose=inf", "env.reward.base_pose"),
    ("env.gait.hip_pitch=nan", "env.gait.hip_pitch"),
    ("train.seed=99999999999999999999", "train.seed"),
    ("sac.lr=true", "sac.lr:expectedanumber"),
]


@pytest.mark.parametrize(("override", "needle"), BAD_TRAIN, ids=[b[0] for b in BAD_TRAIN])
def test_bad_training_config_is_one_line_and_leaves_no_folder(
    tmp_path: Path, override: str, needle: str
) -> None:
    out = tmp_path / "run"
    code, text = mela("pretrain", "fall-recovery", *SETS, "--set", override, "--out", out)
    assert_one_line_error(code, text, needle)
    assert not out.exists()


def _bad_preset(tmp_path: Path, content: bytes) -> Path:
    p = tmp_path / "p.toml"
    p.write_bytes(content)
    return p


@pytest.mark.parametrize(
    ("content", "needle"),
    [(b"description = '\xff\xfe'\n", "notUTF-8"), (b"", "isempty")],
    ids=["not-utf8", "empty"],
)
def test_bad_preset_file(tmp_path: Path, content: bytes, needle: str) -> None:
    p = _bad_preset(tmp_path, content)
    code, text = mela("pretrain", "fall-recovery", "--preset", p, "--out", tmp_path / "r")
    assert_one_line_error(code, text, needle)
    assert not (tmp_path / "r").exists()


def test_out_paths_that_cannot_be_a_run_folder(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    for out, needle in ((f, "isafile"), (f / "sub", "cannotmakearunfolder")):
        code, text = mela("pretrain", "fall-recovery", *SETS, "--out", out)
        assert_one_line_error(code, text, needle)
    assert f.read_text() == "x"


@pytest.mark.parametrize(
    ("scenario", "override"),
    [
        ("gravel", "sizes_m=[-1]"),
        ("rough-planks", "size_m=[0,0,0]"),
        ("inclined-slabs", "top_m=[1,-1]"),
    ],
)
def test_bad_scenario_parameters(tmp_path: Path, scenario: str, override: str) -> None:
    code, text = mela(
        "eval", "--scenario", scenario, "--policy", "baseline", "--set", override,
        "--out", tmp_path / "e",
    )  # fmt: skip
    assert code == EXIT_BAD_INPUT and "Traceback" not in text, text
    assert all(ln.startswith("error: ") for ln in text.splitlines() if ln.strip()), text
    assert not (tmp_path / "e").exists()


def test_eval_out_that_is_a_file_fails_before_any_episode(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    code, text = mela("eval", "--scenario", "fall-poses", "--policy", "baseline", "--out", f)
    assert_one_line_error(code, text, "isafile")


def test_analyze_spectrum_seconds_inf_and_junk_npy(tmp_path: Path) -> None:
    run = shared_run("fall-recovery")
    code, text = mela("analyze", "spectrum", run, "--seconds", "inf", "--out", tmp_path / "a")
    assert_one_line_error(code, text, "--seconds")
    junk = tmp_path / "junk.npy"
    junk.write_bytes(os.urandom(300))
    code, text = mela(
        "env", "watch", "fall-recovery", "--actions", junk, "--out", tmp_path / "w.gif"
    )
    assert_one_line_error(code, text, "--actions")


def test_scenarios_list_names_every_scenario_with_its_rule() -> None:
    from melacli.eval.scenarios import SCENARIOS

    code, text = mela("scenarios", "list")
    assert code == 0, text
    for name in SCENARIOS:
        assert name in text
    assert "episode_s=" in text and "success rule" in text


# ---------------------------------------------------------------------- damaged and planted
class _Planted:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, tuple[str]]:
        return (os.system, (f"touch {self.marker}",))


def test_planted_pickle_in_a_run_folder_is_refused_without_running(tmp_path: Path) -> None:
    run = copy_run(shared_run("fall-recovery"), tmp_path / "run")
    marker = tmp_path / "ran"
    for name in ("checkpoint.pt", "policy.pt"):
        torch.save({"format": "mela-checkpoint", "x": _Planted(marker)}, run / name)
    code, text = mela("pretrain", "fall-recovery", "--resume", run)
    assert_one_line_error(code, text, "refused")
    with pytest.raises(MelaError, match="refused"):
        load_policy(run)
    assert not marker.exists(), "the planted pickle ran"


def _middle_of_largest_tensor(path: Path) -> int:
    """Byte offset of the middle of the largest tensor storage inside a torch zip file."""
    import zipfile

    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    raw = path.read_bytes()
    off = info.header_offset
    n = int.from_bytes(raw[off + 26 : off + 28], "little")
    m = int.from_bytes(raw[off + 28 : off + 30], "little")
    return off + 30 + n + m + info.file_size // 2


def test_flipped_bytes_and_non_finite_weights_are_refused(tmp_path: Path) -> None:
    src = shared_run("fall-recovery") / "policy.pt"
    data = bytearray(src.read_bytes())
    rng = random.Random(19)
    for _ in range(2000):
        data[rng.randrange(len(data))] ^= 0xFF
    bad = tmp_path / "flipped.pt"
    bad.write_bytes(bytes(data))
    code, text = mela("eval", "--scenario", "fall-poses", "--policy", bad, "--out", tmp_path / "e")
    assert_one_line_error(code, text, "flipped.pt")
    one = bytearray(src.read_bytes())
    one[_middle_of_largest_tensor(src)] ^= 1  # inside a weight record: only the CRC tells
    (tmp_path / "one.pt").write_bytes(bytes(one))
    with pytest.raises(MelaError, match="damaged|cannot be read"):
        load_policy(tmp_path / "one.pt")
    blob = torch.load(src, weights_only=True)
    key = next(iter(blob["state_dict"]))
    blob["state_dict"][key] = blob["state_dict"][key] * float("nan")
    torch.save(blob, tmp_path / "nan.pt")
    with pytest.raises(MelaError, match="not finite|NaN"):
        load_policy(tmp_path / "nan.pt")


def test_npz_that_no_longer_matches_its_sidecar_is_refused(tmp_path: Path) -> None:
    from melacli.export import export_policy, load_exported

    run = copy_run(shared_run("fall-recovery"), tmp_path / "run")
    npz, _ = export_policy(run, "npz", tmp_path / "x" / "p.npz")
    load_exported(npz)
    with open(npz, "ab") as f:
        f.write(b"\0")
    with pytest.raises(MelaError, match="sha256"):
        load_exported(npz)


def test_eval_fails_an_episode_whose_actions_are_not_finite() -> None:
    from melacli.eval.rollout import run_episode
    from melacli.eval.scenarios import SCENARIOS

    class NaNPolicy:
        def reset(self, env: Any) -> None:
            pass

        def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, None]:
            return np.full(12, np.nan), None

    s = SCENARIOS["fall-poses"]
    r = run_episode(s, s.params(["pose=stand", "episode_s=1"]), NaNPolicy(), 0, 0)  # type: ignore[arg-type]
    assert not r.success and r.metrics["nonfinite_action"]


def test_non_finite_loss_stops_training_and_keeps_the_last_checkpoint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import melacli.train.sac as sac

    real = sac.SAC.update

    def update(self: Any, batch: dict) -> dict:
        m = real(self, batch)
        return m | {"loss/critic": float("nan")} if self.n_updates > 60 else m

    monkeypatch.setattr(sac.SAC, "update", update)
    run = tmp_path / "run"
    with pytest.raises(MelaError, match="diverged.*last good state") as e:
        train_tiny("fall-recovery", run, "sac.warmup=100", "train.checkpoint_every=100")
    assert e.value.exit_code == EXIT_FAILURE
    assert load_checkpoint(run)["samples"] < 400
    assert not [p for p in run.iterdir() if ".tmp" in p.name]


# --------------------------------------------------------------- signals between any two steps
def _signal_after(monkeypatch: pytest.MonkeyPatch, steps: int, sig: int) -> None:
    """The next Trainer raises ``sig`` in this process right after its env step ``steps``."""
    import melacli.train.stages as stages

    base = stages.Trainer

    class Signalled(base):  # type: ignore[misc, valid-type]
        def __init__(self, *a: Any, **k: Any) -> None:
            super().__init__(*a, **k)
            step, n = self.venv.step, [0]

            def counted(actions: np.ndarray) -> Any:
                out = step(actions)
                n[0] += 1
                if n[0] == steps:
                    signal.raise_signal(sig)
                return out

            self.venv.step = counted  # type: ignore[method-assign]

    monkeypatch.setattr(stages, "Trainer", Signalled)


def _assert_same_end(a: Path, b: Path) -> None:
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    assert ca["samples"] == cb["samples"]
    for k in ("actor", "critic", "critic_target"):
        assert_same_state(ca["sac"][k], cb["sac"][k])
    assert torch.equal(ca["sac"]["log_alpha"], cb["sac"]["log_alpha"])
    np.testing.assert_array_equal(ca["replay"]["obs"], cb["replay"]["obs"])
    assert_same_state(load_policy(a)[0].state_dict(), load_policy(b)[0].state_dict())
    rows = [
        [ln.split(",")[0] for ln in (r / "metrics.csv").read_text().splitlines()] for r in (a, b)
    ]
    assert rows[0] == rows[1], "metrics.csv rows differ"


# steps of 2 samples: off every log/checkpoint boundary, in the warm-up and after it
@pytest.mark.parametrize(
    ("sig", "steps"),
    [(signal.SIGINT, 137), (signal.SIGTERM, 151), (signal.SIGINT, 63)],
    ids=["sigint-137", "sigterm-151", "sigint-63"],
)
@pytest.mark.parametrize("overlap", ["true", "false"])
def test_signal_between_any_two_steps_then_resume_is_exact(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sig: int, steps: int, overlap: str
) -> None:
    from melacli.train.stages import resume

    extra = (*RESUME, f"train.overlap={overlap}")
    straight = shared_run("fall-recovery", *extra)
    run = tmp_path / "b"
    _signal_after(monkeypatch, steps, sig)
    res = train_tiny("fall-recovery", run, *extra)
    assert res.interrupted and res.samples == 2 * steps
    monkeypatch.undo()
    res = resume(run)
    assert res.samples == 400 and not res.interrupted
    _assert_same_end(straight, run)


def test_interrupted_cli_run_exits_3(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    _signal_after(monkeypatch, 70, signal.SIGINT)
    code, text = mela("pretrain", "fall-recovery", *SETS, "--out", tmp_path / "r")
    assert code == EXIT_INTERRUPTED, text
    assert "--resume" in text


def test_lock_refuses_a_second_writer_and_a_resume_of_a_running_run(tmp_path: Path) -> None:
    run = copy_run(shared_run("fall-recovery"), tmp_path / "run")
    stale = run / ".checkpoint.pt.tmp999999"
    stale.write_bytes(b"half")
    lock = RunLock(run).acquire("test")  # as a training process would hold it
    assert not stale.exists(), "stale temporary file not removed"
    try:
        code, text = mela("pretrain", "fall-recovery", "--resume", run)
        assert_one_line_error(code, text, "inuse")
        code, text = mela("pretrain", "fall-recovery", *SETS, "--out", run)
        assert_one_line_error(code, text, "inuse")
    finally:
        lock.release()


# ------------------------------------------------------------------------- other processes
def _python(code: str, *args: Any, fsize: int | None = None, timeout: float = 240) -> Any:
    def limit() -> None:
        os.nice(19)
        if fsize is not None:
            resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))

    return subprocess.run(
        [sys.executable, "-c", code, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        preexec_fn=limit,
        cwd=TESTS,
    )


def _mela(*args: Any, fsize: int | None = None) -> Any:
    return _python("from melacli.cli.app import app; app()", *args, fsize=fsize)


KILL = """
import os, signal, sys
sys.path.insert(0, {tests!r})
from pathlib import Path
import torch
import melacli.env.vector as vector
from helpers_train import train_tiny
mode, k, out = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
if mode == "step":
    real = vector.VectorEnv.step
    n = [0]
    def step(self, a):
        n[0] += 1
        if n[0] == k:
            os.kill(os.getpid(), signal.SIGKILL)
        return real(self, a)
    vector.VectorEnv.step = step
else:  # in the k-th checkpoint write, half of it on disk
    real = torch.save
    n = [0]
    def save(obj, f, *a, **kw):
        if "checkpoint" in getattr(f, "name", ""):
            n[0] += 1
            if n[0] == k:
                f.write(b"PK" * 5000)
                f.flush()
                os.kill(os.getpid(), signal.SIGKILL)
        return real(obj, f, *a, **kw)
    torch.save = save
train_tiny("fall-recovery", out, *{resume!r})
"""


@pytest.mark.parametrize(
    ("mode", "k"),
    [("step", random.Random(19).randrange(101, 199)), ("step", 40), ("write", 2)],
    ids=["step-random", "step-before-first-checkpoint", "in-checkpoint-write"],
)
def test_kill_9_anywhere_then_resume_is_exact(tmp_path: Path, mode: str, k: int) -> None:
    from melacli.train.stages import resume

    run = tmp_path / "run"
    res = _python(KILL.format(tests=str(TESTS), resume=RESUME), mode, k, run)
    assert res.returncode == -signal.SIGKILL, res.stderr[-2000:]
    if not (run / "checkpoint.pt").exists():  # killed before the first checkpoint
        with pytest.raises(MelaError, match="no checkpoint.pt"):
            resume(run)
        return
    if mode == "write":
        assert [p for p in run.iterdir() if ".tmp" in p.name], "expected the killed write's file"
    res2 = resume(run)
    assert res2.samples == 400
    assert not [p for p in run.iterdir() if ".tmp" in p.name], "stale temporary file left"
    _assert_same_end(shared_run("fall-recovery", *RESUME), run)


HANG = """
import sys
sys.path.insert(0, {tests!r})
from pathlib import Path
from helpers_train import train_tiny
def boom(row):
    raise RuntimeError("injected")
train_tiny("fall-recovery", Path(sys.argv[1]), "train.env_processes=1", report=boom)
"""


def test_an_error_with_env_worker_processes_exits_instead_of_hanging(tmp_path: Path) -> None:
    res = _python(HANG.format(tests=str(TESTS)), tmp_path / "r", timeout=300)
    assert res.returncode == 1 and "injected" in res.stderr, res.stderr[-2000:]
    assert not (tmp_path / "r").exists()  # nothing resumable: the folder is removed


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def test_full_disk_during_training_keeps_the_previous_checkpoint(tmp_path: Path) -> None:
    run = copy_run(shared_run("fall-recovery"), tmp_path / "run")
    cfg = json.loads((run / "config.json").read_text())
    cfg["train"]["total_samples"] = 600
    (run / "config.json").write_text(json.dumps(cfg))
    before = {k: v for k, v in _files(run).items() if k.endswith(".pt")}
    res = _mela("pretrain", "fall-recovery", "--resume", run, fsize=100_000)
    assert res.returncode == EXIT_FAILURE, res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "cannot write" in res.stderr, res.stderr
    after = _files(run)
    assert {k: after[k] for k in before} == before
    assert not [p for p in run.iterdir() if ".tmp" in p.name]


def test_full_disk_during_eval_keeps_the_previous_files(tmp_path: Path) -> None:
    out = tmp_path / "e"
    out.mkdir()
    (out / "summary.json").write_text('{"old": 1}')
    args = ("eval", "--scenario", "fall-poses", "--set", "pose=stand", "--set", "episode_s=1")
    res = _mela(*args, "--episodes", "1", "--policy", "baseline", "--out", out, fsize=4096)
    assert res.returncode == EXIT_FAILURE, res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "cannot write" in res.stderr, res.stderr
    assert (out / "summary.json").read_text() == '{"old": 1}'
    assert not [p for p in out.rglob("*") if ".tmp" in p.name]


@pytest.mark.parametrize("fmt", ["onnx", "torchscript", "npz"])
def test_full_disk_during_export_keeps_the_previous_file(tmp_path: Path, fmt: str) -> None:
    run = shared_run("fall-recovery")
    dest = tmp_path / "x" / f"p.{fmt}"
    dest.parent.mkdir()
    dest.write_bytes(b"old")
    res = _mela("export", run, "--format", fmt, "--out", dest, fsize=2048)
    assert res.returncode == EXIT_FAILURE, res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "cannot write" in res.stderr, res.stderr
    assert dest.read_bytes() == b"old"
    assert not [p for p in dest.parent.iterdir() if ".tmp" in p.name]
    shutil.rmtree(dest.parent)
