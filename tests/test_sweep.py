"""``mela sweep`` and ``mela eval --backend ray``: the spec and its errors (no Ray needed), then on
one local Ray (``num_cpus=2``, shared by the module): sweep runs equal the same runs made by
hand, a re-run skips them, Ctrl-C saves and a re-run resumes, Ray episodes equal the local
pool's. The two-node cluster test is in test_sweep_cluster.py (it needs its own Ray)."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from helpers_train import TINY
from typer.testing import CliRunner

from melacli.cli.app import app
from melacli.errors import MelaError

runner = CliRunner()
SETS = [a for t in TINY for a in ("--set", t)]
TIMING = ("wall_s", "samples_per_s", "peak_rss_mb")


def mela(*args: str | Path) -> tuple[int, str]:
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res.exit_code, res.output


def metrics_rows(run: Path) -> list[dict[str, str]]:
    import csv

    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def assert_same_metrics(a: Path, b: Path) -> None:
    """Every metrics.csv column but the wall-clock ones is the same, row by row."""
    ra, rb = metrics_rows(a), metrics_rows(b)
    assert ra and len(ra) == len(rb)
    assert list(ra[0]) == list(rb[0])
    for x, y in zip(ra, rb):
        for c in x:
            if c not in TIMING:
                assert x[c] == y[c], (x["samples"], c)


# ------------------------------------------------------------------- without Ray: spec, errors
def test_help_imports_neither_torch_mujoco_nor_ray() -> None:
    code = (
        "import sys\nfrom melacli.cli.app import app\n"
        "for args in (['--help'], ['sweep', '--help'], ['eval', '--help']):\n"
        "    try:\n        app(args)\n    except SystemExit:\n        pass\n"
        "print(sorted(m for m in ('torch', 'mujoco', 'ray') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"
    assert "--address" in out.stdout and "--backend" in out.stdout


def test_without_ray_a_one_line_error_names_the_extra(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    out = tmp_path / "sw"
    for args in (
        ["sweep", "pretrain", "fall-recovery", "--seeds", "0", *SETS, "--out", out],
        [
            "eval",
            "--scenario",
            "flat",
            "--policy",
            "baseline",
            "--backend",
            "ray",
            "--out",
            tmp_path / "ev",
        ],
    ):
        code, text = mela(*args)
        lines = [ln for ln in text.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1, text
        assert lines[0].startswith("error: ") and "mela[cluster]" in lines[0], text
        assert "Traceback" not in text
    assert not out.exists() and not (tmp_path / "ev").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["pretrain", "walking", "--seeds", "0"], "stage: 'walking'"),
        (["pretrain", "fall-recovery"], "--seeds: required"),
        (["pretrain", "fall-recovery", "--seeds", "0,x"], "--seeds: 'x'"),
        (["pretrain", "fall-recovery", "--seeds", "0,0"], "repeats a seed"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--grid", "sac.lr"], "--grid sac.lr"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--grid", "train.seed=1,2"], "--seeds"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--grid", "sac.nope=1,2"], "sac.nope"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--grid", "sac.lr=true,1"], "sac.lr"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--architecture", "moe"], "cotrain"),
        (["pretrain", "fall-recovery", "--seeds", "0", "--preset", "nope"], "preset: 'nope'"),
        (["cotrain", "trotting", "--seeds", "0"], "stage: cotrain takes no stage"),
        (["cotrain", "--seeds", "0", "--architecture", "mlp"], "architectures"),
        (["cotrain", "--seeds", "0", "--trotting", "no/such/run"], "--trotting: no/such/run"),
        (["--seeds", "0"], "command:"),
        ([], "nothing to run"),
    ],
)
def test_bad_sweep_input_is_one_line_naming_the_field(
    tmp_path: Path, args: list[str], needle: str
) -> None:
    out = tmp_path / "sw"
    code, text = mela("sweep", *args, *(SETS if args else []), *(["--out", out] if args else []))
    lines = [ln for ln in text.splitlines() if ln.strip()]
    assert code == 2, text
    assert lines and all(ln.startswith("error: ") for ln in lines) and len(lines) == 1, text
    assert needle in text, (needle, text)
    assert not out.exists()


def test_spec_expands_to_the_runs_a_hand_command_makes(tmp_path: Path) -> None:
    from melacli.sweep.spec import expand, load_spec_toml, make_spec, split_values

    assert split_values("[64,64],[256, 256]") == ["[64,64]", "[256, 256]"]
    assert split_values('"a,b",1e-4') == ['"a,b"', "1e-4"]
    spec = make_spec(
        {
            "command": "pretrain",
            "stage": "fall-recovery",
            "seeds": [0, 3],
            "grid": {"sac.lr": ["1e-4", "3e-4"], "sac.actor_hidden": ["[32,32]", "[16,16]"]},
            "overrides": [t for t in TINY if not t.startswith("sac.actor_hidden")],
        }
    )
    runs = expand(spec)
    assert len(runs) == 8 and len({r.name for r in runs}) == 8
    r = runs[1]
    assert (r.setting, r.seed) == ("paper sac.lr=1e-4 sac.actor_hidden=[32,32]", 3)
    assert r.overrides[-1] == "train.seed=3" and "sac.lr=1e-4" in r.overrides
    assert r.cpus == 2.0  # TINY: one env thread + the learner
    assert r.argv[:5] == ["mela", "pretrain", "fall-recovery", "--preset", "paper"]
    toml = tmp_path / "s.toml"
    toml.write_text(
        'command = "pretrain"\nstage = "fall-recovery"\nseeds = [0, 3]\n'
        f"overrides = {json.dumps(spec.overrides)}\n"
        '[grid]\n"sac.lr" = [1e-4, 3e-4]\n"sac.actor_hidden" = [[32, 32], [16, 16]]\n'
    )
    from_toml = expand(load_spec_toml(toml))
    from melacli.train.runconfig import load_run_config

    for a, b in zip(runs, from_toml):
        assert a.seed == b.seed
        ca = load_run_config(a.stage, a.preset, a.overrides)
        assert ca == load_run_config(b.stage, b.preset, b.overrides)
    bad = tmp_path / "bad.toml"
    bad.write_text('command = "pretrain"\nstage = "cotrain"\nseeds = [0]\n')
    with pytest.raises(MelaError, match="bad.toml: stage 'cotrain' does not go with"):
        load_spec_toml(bad)


def test_a_folder_holding_another_sweep_is_refused(tmp_path: Path) -> None:
    from melacli.sweep.folder import open_sweep
    from melacli.sweep.spec import make_spec

    base = {"command": "pretrain", "stage": "fall-recovery", "seeds": [0], "overrides": TINY}
    open_sweep(tmp_path / "sw", make_spec(base))
    assert open_sweep(tmp_path / "sw", None).spec == make_spec(base)  # --out alone
    with pytest.raises(MelaError, match="--out: .* holds a different sweep \\(seeds differ\\)"):
        open_sweep(tmp_path / "sw", make_spec(base | {"seeds": [0, 1]}))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    with pytest.raises(MelaError, match="not empty and holds no sweep.json"):
        open_sweep(tmp_path / "other", make_spec(base))


# -------------------------------------------------------------------------- on a local Ray
@pytest.fixture(scope="module")
def local_ray() -> Any:
    """One local Ray of 2 CPUs for every test of this module (start-up costs seconds)."""
    ray = pytest.importorskip("ray", reason="ray not installed: pip install 'mela[cluster]'")
    if ray.is_initialized():
        ray.shutdown()
    ray.init(
        num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING
    )
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def tiny_sweep(local_ray: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``mela sweep`` of two tiny fall-recovery runs (seeds 0 and 1), finished."""
    out = tmp_path_factory.mktemp("sweeps") / "sw"
    code, text = mela("sweep", "pretrain", "fall-recovery", "--seeds", "0,1", *SETS, "--out", out)
    assert code == 0, text
    return out


def test_sweep_runs_equal_the_same_runs_by_hand(tiny_sweep: Path, tmp_path: Path) -> None:
    plans = json.loads((tiny_sweep / "sweep.json").read_text())["runs"]
    assert [p["name"] for p in plans] == ["paper-seed0", "paper-seed1"]
    for p in plans:
        assert p["argv"][:3] == ["mela", "pretrain", "fall-recovery"]
        code, text = mela(*p["argv"][1:], "--out", tmp_path / p["name"])
        assert code == 0, text
        assert_same_metrics(tiny_sweep / "runs" / p["name"], tmp_path / p["name"])
    summary = json.loads((tiny_sweep / "summary.json").read_text())
    assert [r["state"] for r in summary["runs"]] == ["finished", "finished"]
    last = metrics_rows(tiny_sweep / "runs" / "paper-seed1")[-1]
    assert summary["runs"][1]["eval"]["eval/return"] == pytest.approx(float(last["eval/return"]))
    (setting,) = summary["settings"]
    ret = setting["metrics"]["eval/return"]
    values = [r["eval"]["eval/return"] for r in summary["runs"]]
    assert ret["n"] == 2 and ret["mean"] == pytest.approx(sum(values) / 2)
    assert ret["min"] == min(values) and ret["max"] == max(values)
    assert (tiny_sweep / "learning_curves.png").stat().st_size > 1000


def test_rerunning_a_finished_sweep_skips_its_runs(tiny_sweep: Path) -> None:
    before = {p: p.stat().st_mtime_ns for p in (tiny_sweep / "runs").rglob("checkpoint.pt")}
    code, text = mela("sweep", "--out", tiny_sweep)
    assert code == 0 and "skipped" in text, text
    assert {p: p.stat().st_mtime_ns for p in before} == before


def test_ctrl_c_saves_the_runs_and_a_rerun_resumes_them(tiny_sweep: Path, tmp_path: Path) -> None:
    from melacli.checkpoint import load_checkpoint, load_policy
    from melacli.sweep.folder import open_sweep
    from melacli.sweep.runner import RunProgress, run_sweep
    from melacli.sweep.spec import make_spec

    spec = make_spec(
        {"command": "pretrain", "stage": "fall-recovery", "seeds": [0, 1], "overrides": TINY}
    )
    sw = open_sweep(tmp_path / "sw", spec)

    def ctrl_c(runs: list[RunProgress]) -> None:
        if any(r.state == "running" and 0 < r.samples < 400 for r in runs):
            raise KeyboardInterrupt  # as Ctrl-C in the driver's loop

    res = run_sweep(sw, report=ctrl_c, poll_s=0.1)
    assert res.interrupted
    states = {r.name: r.state for r in res.runs}
    stopped = [n for n, st in states.items() if st == "interrupted"]
    assert stopped and set(states.values()) <= {"interrupted", "cancelled"}, states
    for name in stopped:  # saved mid-run (the other waited for the 2 CPUs, or was stopped too)
        assert 0 < load_checkpoint(tmp_path / "sw" / "runs" / name)["samples"] < 400
    res = run_sweep(open_sweep(tmp_path / "sw", None), poll_s=0.2)
    assert not res.interrupted and {r.state for r in res.runs} == {"finished"}
    for name in ("paper-seed0", "paper-seed1"):
        a, _ = load_policy(tiny_sweep / "runs" / name)
        b, _ = load_policy(tmp_path / "sw" / "runs" / name)
        for k, v in a.state_dict().items():
            assert v.equal(b.state_dict()[k]), (name, k)
    status = json.loads((tmp_path / "sw" / "status" / f"{stopped[0]}.json").read_text())
    assert status["how"] == "resumed" and status["samples"] == 400


def test_eval_on_ray_equals_the_local_process_pool(
    local_ray: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import h5py
    import numpy as np

    from melacli.checkpoint import save_policy
    from melacli.eval.runner import evaluate
    from melacli.nets import build_actor

    monkeypatch.chdir(tmp_path)  # a relative policy path: Ray workers start elsewhere
    actor = build_actor("expert", expert_hidden=(16,), seed=0)
    save_policy(tmp_path / "p.pt", actor, {"task": "fall-recovery"}, {})
    kw: dict[str, Any] = dict(episodes=3, overrides=["episode_s=0.4"], seed=7, workers=2)
    a = evaluate("fall-poses", "p.pt", out_dir=tmp_path / "a", **kw)
    b = evaluate("fall-poses", "p.pt", out_dir=tmp_path / "b", backend="ray", **kw)
    assert a.summary["scenarios"] == b.summary["scenarios"]
    from melacli.eval.runner import evaluate_many

    cmp_path, _ = evaluate_many(  # side by side: one Ray serves both policies
        "fall-poses", ["p.pt", "baseline"], 3, 2, 7, ["episode_s=0.4"], tmp_path / "c",
        backend="ray",
    )  # fmt: skip
    mine = [json.loads(f.read_text()) for f in sorted(cmp_path.parent.glob("*/summary.json"))]
    assert a.summary["scenarios"] in [m["scenarios"] for m in mine] and len(mine) == 2
    with h5py.File(a.traces_path) as fa, h5py.File(b.traces_path) as fb:
        for ep in ("episode_0000", "episode_0002"):
            for k in ("base_pos", "torque", "action"):
                np.testing.assert_array_equal(
                    fa[f"fall-poses/{ep}/{k}"][()], fb[f"fall-poses/{ep}/{k}"][()]
                )


def test_cotrain_sweep_run_equals_the_same_run_by_hand(local_ray: Any, tmp_path: Path) -> None:
    tiny = [a for t in TINY if "hidden" not in t for a in ("--set", t)]  # the shipped experts'
    out = tmp_path / "sw"
    code, text = mela(
        "sweep", "cotrain", "--architecture", "moe", "--seeds", "3", *tiny,
        "--set", "experts=2", "--out", out,
    )  # fmt: skip
    assert code == 0, text
    (plan,) = json.loads((out / "sweep.json").read_text())["runs"]
    assert plan["name"] == "paper_arch=moe-seed3" and plan["argv"][1] == "cotrain"
    code, text = mela(*plan["argv"][1:], "--out", tmp_path / "hand")
    assert code == 0, text
    assert_same_metrics(out / "runs" / plan["name"], tmp_path / "hand")
    meta = json.loads((out / "runs" / plan["name"] / "meta.json").read_text())
    assert meta["actor"]["arch"] == "moe" and meta["actor"]["n_experts"] == 2


def test_a_failing_run_is_one_line_and_the_others_finish(local_ray: Any, tmp_path: Path) -> None:
    # imitation.samples > 0 validates but the fall-recovery runner refuses it at start
    out = tmp_path / "sw"
    code, text = mela(
        "sweep", "pretrain", "fall-recovery", "--seeds", "0", *SETS,
        "--grid", "imitation.samples=0,10", "--out", out,
    )  # fmt: skip
    assert code == 1, text
    failed = [ln for ln in text.splitlines() if ln.startswith("failed ")]
    assert len(failed) == 1 and "imitation.samples=10" in failed[0], text
    assert "imitation.samples: the reference fit is for the trotting expert" in text
    assert "Traceback" not in text
    summary = json.loads((out / "summary.json").read_text())
    assert [r["state"] for r in summary["runs"]] == ["finished", "failed"]
    assert summary["runs"][1]["error"].startswith("imitation.samples:")
    assert not (out / "runs" / summary["runs"][1]["name"]).exists()  # nothing to resume
