"""``mela eval``: metrics on hand-made traces, the Wilson interval, the runner (files, HDF5
layout, determinism across --workers), policy loading and its errors, the video, the CLI."""

from __future__ import annotations

import json
import math
from typing import Any

import h5py
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from melacli.errors import MelaError
from melacli.eval import metrics as em
from melacli.eval.policies import load_any_policy
from melacli.eval.results import SCHEMA_VERSION
from melacli.eval.rollout import run_episode
from melacli.eval.runner import evaluate
from melacli.eval.scenarios import get_scenario

DT = 0.04


def trace(n: int, **arrays: Any) -> em.Trace:
    """A hand-made trace of ``n`` rows: upright, standing still, unless given."""
    data = {
        "time": DT * np.arange(1, n + 1),
        "tilt": np.zeros(n),
        "height": np.full(n, 0.48),
        "trunk_contact": np.zeros(n, bool),
        "foot_contact": np.ones((n, 4), bool),
        "forward_speed": np.zeros(n),
        "torque": np.zeros((n, 12)),
        "rpy": np.zeros((n, 3)),
        "base_pos": np.zeros((n, 3)),
        "goal": np.zeros((n, 2)),
        "yaw_rate": np.zeros(n),
        "reward": np.zeros(n),
    }
    info = arrays.pop("info", None) or {}
    data.update(arrays)
    return em.Trace(data=data, torque_limit=np.full(12, 100.0), info=info)


def trot_contacts(n: int, start: int) -> np.ndarray:
    """All feet down before ``start``; then pairs (FL, HR) / (FR, HL) alternate every 0.3 s."""
    c = np.ones((n, 4), bool)
    for i in range(start, n):
        a = ((i - start) // 8) % 2 == 0
        c[i] = [a, not a, not a, a]
    return c


# --- metrics on hand-made traces ------------------------------------------------------------
def test_restore_time_after_a_fall() -> None:
    n = 100
    tilt = np.zeros(n)
    tilt[30:50] = math.radians(80)  # fallen from row 30 (t = 1.24 s) to row 49
    tilt[50:52] = math.radians(20)  # upright for 2 rows only: not held
    tilt[52:54] = math.radians(40)
    tr = trace(n, tilt=tilt)  # upright again from row 54 (t = 2.2 s)
    assert em.restore_time(tr, 1.0) == pytest.approx(2.2 - 1.0)
    assert em.fall_count(tr) == 1
    assert not em.fallen(tr)[29] and em.fallen(tr)[30]
    tilt[60:62] = math.radians(65)  # a second fall, after being upright again
    tilt[62:64] = math.radians(50)  # neither upright nor fallen: the same fall
    tilt[64:66] = math.radians(65)
    assert em.fall_count(trace(n, tilt=tilt)) == 2
    start_down = trace(n, tilt=tilt, info={"start_upright": False})
    start_down.data["tilt"][:5] = math.radians(90)  # lying at the start: not a fall
    assert em.fall_count(start_down) == 2


def test_restore_time_zero_when_never_lost_none_when_never_regained() -> None:
    assert em.restore_time(trace(50), 0.5) == 0.0
    low = np.full(50, 0.48)
    low[20:] = 0.3  # height below 80 % of 0.48 m
    assert em.restore_time(trace(50, height=low), 0.4) is None
    assert not em.ends_upright(trace(50, height=low))


def test_resume_time_from_the_contact_pattern() -> None:
    n = 80
    tr = trace(n, foot_contact=trot_contacts(n, start=20))
    # restored at row 10 (t = 0.44); (FL, HR) dominates from row 20, (FR, HL) from row 28
    assert em.trot_pattern_time(tr, 0.44) == pytest.approx(DT * 29)
    assert em.resume_time(tr, 0.44) == pytest.approx(DT * 29 - 0.44)
    assert em.resume_time(trace(n), 0.44) is None  # all four feet down, no speed: standing


def test_resume_time_from_forward_speed() -> None:
    n = 60
    v = np.zeros(n)
    v[30:] = 0.3  # the reference speed from row 30
    tr = trace(n, forward_speed=v)
    # trailing 0.6 s (15 rows) mean reaches 0.15 m/s when 8 of 15 rows are at 0.3: row 37
    assert em.speed_recovered_time(tr, 0.04) == pytest.approx(DT * 38)
    assert em.resume_time(tr, 0.04) == pytest.approx(DT * 38 - 0.04)


def test_fall_recoveries_per_fall_medians_and_share() -> None:
    n = 150
    tilt = np.zeros(n)
    tilt[20:30] = math.radians(80)  # fall 1 at row 20 (t = 0.84 s), upright from row 30 (1.24 s)
    tilt[60:70] = math.radians(80)  # fall 2 at row 60 (t = 2.44 s), upright from row 75 (3.04 s)
    tilt[70:75] = math.radians(40)
    tilt[120:] = math.radians(80)  # fall 3 at row 120 (t = 4.84 s): never recovered
    # trotting: (FL, HR) from row 36, (FR, HL) from row 44 (t = 1.8 s); after fall 2, pattern
    # restarted at row 80: (FR, HL) dominates again at row 88 (t = 3.56 s)
    c = trot_contacts(n, start=36)
    c[75:80] = True
    c[80:] = trot_contacts(n - 80, start=0)
    tr = trace(n, tilt=tilt, foot_contact=c)
    assert em.fall_times(tr) == pytest.approx([0.84, 2.44, 4.84])
    rec = em.fall_recoveries(tr)
    # restores 0.4 and 0.6 s; resumes 1.8 - 1.24 = 0.56 and 3.56 - 3.04 = 0.52 s
    assert rec["fall_restore_s"] == pytest.approx(0.5)
    assert rec["fall_resume_s"] == pytest.approx(0.54)
    assert rec["fall_recover_s"] == pytest.approx((0.96 + 1.12) / 2)
    assert rec["falls_recovered"] == pytest.approx(2 / 3)
    no_trot = em.fall_recoveries(tr, trots=False)
    assert no_trot["falls_recovered"] == pytest.approx(2 / 3)
    assert math.isnan(no_trot["fall_resume_s"])
    quiet = em.fall_recoveries(trace(50))
    assert all(math.isnan(v) for v in quiet.values())
    m = em.episode_metrics(tr, None, tracks_target=False)
    assert m["falls"] == 3 and m["falls_recovered"] == pytest.approx(2 / 3)


def test_torque_saturation_share_and_peaks() -> None:
    tau = np.zeros((10, 12))
    tau[:5, 0] = 99.0  # 0.99 x 100 Nm: saturated
    tau[:5, 1] = -100.0
    tau[5:, 2] = 98.0  # not
    rpy = np.zeros((10, 3))
    rpy[3] = [0.2, -0.4, 0.0]
    tr = trace(10, torque=tau, rpy=rpy)
    assert em.torque_saturation(tr) == pytest.approx(10 / 120)
    roll, pitch = em.peak_roll_pitch(tr)
    assert roll == pytest.approx(math.degrees(0.2)) and pitch == pytest.approx(math.degrees(0.4))


def test_heading_and_distance_errors() -> None:
    n = 4
    goal = np.tile([1.0, 1.0], (n, 1))
    rpy = np.zeros((n, 3))
    tr = trace(n, goal=goal, rpy=rpy)
    assert np.degrees(em.heading_error(tr)) == pytest.approx(np.full(n, 45.0))
    assert em.distance_error(tr) == pytest.approx(np.full(n, math.sqrt(2)))
    near = trace(n, goal=np.full((n, 2), 0.1))
    assert np.isnan(em.heading_error(near)).all()


def test_wilson_interval() -> None:
    lo, hi = em.wilson_interval(0, 4)
    assert lo == 0.0 and hi == pytest.approx(0.4899, abs=1e-4)
    lo, hi = em.wilson_interval(8, 10)
    assert (lo, hi) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert em.wilson_interval(0, 0) == (0.0, 1.0)


def test_success_rules_on_hand_made_traces() -> None:
    flat = get_scenario("flat")
    n = 100
    moving = trace(n, forward_speed=np.full(n, 0.2))
    assert flat.success(moving, flat.params())
    assert not flat.success(trace(n, forward_speed=np.full(n, 0.1)), flat.params())
    tilt = np.zeros(n)
    tilt[40:45] = math.radians(70)
    assert not flat.success(trace(n, forward_speed=np.full(n, 0.2), tilt=tilt), flat.params())
    box = get_scenario("box-impact")
    p = box.params()  # at 3 s; restore within 3 s; resume within 3 s
    n = 150
    tilt = np.zeros(n)
    tilt[75:85] = math.radians(70)  # fallen 3.04-3.4 s, upright from 3.44 s
    c = trot_contacts(n, start=0)
    assert box.success(trace(n, tilt=tilt, foot_contact=c), p)
    tilt[75:] = math.radians(70)
    assert not box.success(trace(n, tilt=tilt, foot_contact=c), p)


# --- the runner -----------------------------------------------------------------------------
def test_evaluate_writes_summary_and_traces_in_the_documented_layout(tmp_path) -> None:
    out = tmp_path / "ev"
    res = evaluate("flat", "baseline", episodes=2, overrides=["episode_s=0.4"], out_dir=out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema_version"] == SCHEMA_VERSION and summary["mela_version"]
    s = summary["scenarios"]["flat"]
    assert s["episodes"] == 2 and len(s["per_episode"]) == 2
    assert 0 <= s["success_ci95"][0] <= s["success_ci95"][1] <= 1
    assert s["metrics"]["forward_speed_m_s"]["n"] == 2
    assert res.traces_path == out / "traces.h5"
    assert not list(out.glob(".*tmp*"))  # atomic: no temp file left
    with h5py.File(out / "traces.h5", "r") as f:
        assert f.attrs["format"] == "mela-eval-traces"
        assert f.attrs["schema_version"] == SCHEMA_VERSION
        assert json.loads(f.attrs["config"])["flat"]["episode_s"] == 0.4
        assert json.loads(f.attrs["policy"])["kind"] == "baseline"
        ep = f["flat/episode_0000"]
        assert set(json.loads(f["flat"].attrs["params"])) >= {"episode_s", "lead_m"}
        for k, (shape, _) in em.TRACE_FIELDS.items():
            if k == "gate":
                assert k not in ep  # the baseline has no gate
                continue
            dims = [x.strip() for x in shape.strip("()").split(",") if x.strip()]
            assert ep[k].ndim == len(dims) and ep[k].shape[0] == 10, k
            assert [str(n) for n in ep[k].shape[1:]] == dims[1:], k
        assert ep["foot_contact"].dtype == bool
        assert "base_pose" in ep["reward_terms"]
        assert json.loads(ep.attrs["metrics"])["falls"] == 0
        assert isinstance(bool(ep.attrs["success"]), bool)


def test_same_seed_same_result_regardless_of_workers(tmp_path) -> None:
    kw = dict(episodes=3, overrides=["episode_s=0.4"], seed=7)
    a = evaluate("box-impact", "baseline", workers=1, out_dir=tmp_path / "a", **kw)
    b = evaluate("box-impact", "baseline", workers=2, out_dir=tmp_path / "b", **kw)
    ea, eb = a.summary["scenarios"], b.summary["scenarios"]
    assert ea == eb
    with h5py.File(a.traces_path) as fa, h5py.File(b.traces_path) as fb:
        for k in ("base_pos", "torque", "joint_pos"):
            np.testing.assert_array_equal(
                fa[f"box-impact/episode_0002/{k}"][()], fb[f"box-impact/episode_0002/{k}"][()]
            )


def _tiny_policy(tmp_path, arch: str):
    from melacli.checkpoint import save_policy
    from melacli.nets import build_actor

    actor = build_actor(arch, n_experts=4, expert_hidden=(16,), gate_hidden=(8,), seed=0)
    path = tmp_path / f"{arch}.pt"
    save_policy(path, actor, {"task": "target-following"}, {})
    return path


def test_gated_policy_traces_hold_the_gate_weights(tmp_path) -> None:
    pt = _tiny_policy(tmp_path, "mela")
    pol = load_any_policy(pt)
    assert pol.n_experts == 4
    s = get_scenario("steering-on-spot")
    res = run_episode(s, s.params(["episode_s=0.2"]), pol, seed=0, episode=0)
    gate = res.trace["gate"]
    assert gate.shape == (5, 4)
    np.testing.assert_allclose(gate.sum(axis=1), 1.0, atol=1e-5)
    expert = load_any_policy(_tiny_policy(tmp_path, "expert"))
    assert expert.n_experts == 0
    res2 = run_episode(s, s.params(["episode_s=0.2"]), expert, seed=0, episode=0)
    assert "gate" not in res2.trace.data


def _with_suffix(tmp_path, arch: str, suffix: str) -> tuple[Any, Any, np.ndarray, Any]:
    """A tiny gated policy, the same with ``suffix``, an observation (25,) and the masked
    observation as a (1, 25) tensor."""
    import torch

    pt = _tiny_policy(tmp_path, arch)
    full = load_any_policy(pt)
    obs = np.random.default_rng(0).normal(size=25).astype(np.float32)
    return full, load_any_policy(f"{pt}{suffix}"), obs, torch.as_tensor(obs * full.mask)[None]


@pytest.mark.parametrize("arch", ["mela", "moe"])
def test_one_expert_alone_acts_as_its_network(tmp_path, arch: str) -> None:
    """``POLICY#expert=K``: the action is tanh of expert K's own mean (the gated policy's
    action when its gate is one-hot K), the reported gate is one-hot K, the name and the
    description say which expert (errors: :func:`test_gated_policy_suffix_errors`)."""
    import torch

    full, solo, obs, x = _with_suffix(tmp_path, arch, "#expert=2")
    a, gate = solo.act(obs, None)
    net = full.actor.experts.expert(2)
    with torch.no_grad():
        want = torch.tanh(full.actor.split_output(net(full.actor.expert_in(x)))[0])[0].numpy()
        one_hot = torch.zeros(1, 4)
        one_hot[0, 2] = 1.0
        blended = full.actor.experts.blended_forward(full.actor.expert_in(x), one_hot)
    np.testing.assert_allclose(a, want, atol=1e-6)
    if arch == "mela":  # the blend of one-hot weights is that expert's network
        np.testing.assert_allclose(a, np.tanh(blended[0, :12].numpy()), atol=1e-5)
    assert not np.allclose(a, full.act(obs, None)[0], atol=1e-4)
    np.testing.assert_array_equal(gate, [0.0, 0.0, 1.0, 0.0])
    assert solo.name.endswith("#expert=2") and solo.describe()["expert"] == 2


@pytest.mark.parametrize("arch", ["mela", "moe"])
def test_fixed_gate_blends_the_given_weights(tmp_path, arch: str) -> None:
    """``POLICY#gate=W0,...``: with weights (1, 1, 0, 0) (normalised to 1/2, 1/2) MELA acts as
    the network whose parameters are the mean of experts 0 and 1 (built here by hand), MoE as
    the mean of their outputs; the reported gate is the normalised weights."""
    import copy

    import torch

    full, held, obs, x = _with_suffix(tmp_path, arch, "#gate=1,1,0,0")
    a, gate = held.act(obs, None)
    e0, e1 = full.actor.experts.expert(0), full.actor.experts.expert(1)
    with torch.no_grad():
        xin = full.actor.expert_in(x)
        if arch == "mela":
            mid = copy.deepcopy(e0)
            for p, p0, p1 in zip(mid.parameters(), e0.parameters(), e1.parameters(), strict=True):
                p.copy_((p0 + p1) / 2)
            out = mid(xin)
        else:
            out = (e0(xin) + e1(xin)) / 2
        want = torch.tanh(full.actor.split_output(out)[0])[0].numpy()
    np.testing.assert_allclose(a, want, atol=1e-5)
    np.testing.assert_allclose(gate, [0.5, 0.5, 0.0, 0.0])
    assert held.describe()["fixed_gate"] == [0.5, 0.5, 0.0, 0.0]
    assert held.name.endswith("#gate=1,1,0,0")


@pytest.mark.parametrize(
    ("arch", "suffix", "message"),
    [
        ("mela", "#expert=4", "out of range; .* has experts 0..3"),
        ("expert", "#expert=0", "has no experts"),
        ("mela", "#expert=x", "K with K an expert index"),
        (None, "#expert=0", "not found"),
        ("mela", "#gate=1,0,0", "got 3 weights; .* has 4 experts"),
        ("moe", "#gate=1,-1,0,0", "must be finite, >= 0 and not all 0"),
        ("mela", "#gate=1,x,0,0", "one number per expert"),
        ("expert", "#gate=1", "has no gate"),
    ],
)
def test_gated_policy_suffix_errors(tmp_path, arch: str | None, suffix: str, message: str) -> None:
    """A bad ``#expert=K`` / ``#gate=...`` suffix, or one on an ungated or missing policy, is
    a one-line error that says what to give."""
    base = _tiny_policy(tmp_path, arch) if arch else tmp_path / "missing"
    with pytest.raises(MelaError, match=message):
        load_any_policy(f"{base}{suffix}")


def test_policy_errors_are_clear(tmp_path) -> None:
    with pytest.raises(MelaError, match="not found; give a run folder"):
        load_any_policy(tmp_path / "missing")
    (tmp_path / "p.txt").write_text("x")
    with pytest.raises(MelaError, match="unknown type"):
        load_any_policy(tmp_path / "p.txt")
    (tmp_path / "p.onnx").write_bytes(b"")
    try:
        import melacli.export as export

        has_hook = hasattr(export, "load_exported")
    except ImportError:
        has_hook = False
    if not has_hook:
        with pytest.raises(MelaError, match="need melacli.export"):
            load_any_policy(tmp_path / "p.onnx")
    with pytest.raises(MelaError, match="--episodes"):
        evaluate("flat", "baseline", episodes=0, out_dir=tmp_path / "x")


def test_video_shows_the_gate_beside_the_robot(tmp_path) -> None:
    import imageio.v3 as iio

    from melacli.eval.video import render_video

    pol = load_any_policy(_tiny_policy(tmp_path, "mela"))
    s = get_scenario("flat")
    path = render_video(tmp_path / "v.mp4", s, s.params(["episode_s=0.2"]), pol, 0, 0, 160, 120)
    frames = iio.imread(path)
    assert frames.shape[0] == 6  # reset frame + 5 steps
    assert frames.shape[2] == 160 + 200  # robot + gate panel


# --- the CLI --------------------------------------------------------------------------------
def _app() -> typer.Typer:
    from melacli.cli import eval as cli_eval

    app = typer.Typer()

    @app.callback()
    def main() -> None:
        """test app"""

    cli_eval.register(app)
    return app


def test_cli_eval_prints_the_table_and_errors_in_one_line(tmp_path) -> None:
    runner = CliRunner()
    app = _app()
    r = runner.invoke(
        app,
        [
            "eval",
            "--scenario",
            "motor-failure-rear",
            "--policy",
            "baseline",
            "--episodes",
            "1",
            "--set",
            "episode_s=0.4",
            "--set",
            "at_s=0.12",
            "--out",
            str(tmp_path / "o"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "success" in r.output and "95% CI" in r.output and "torque-saturation" in r.output
    assert (tmp_path / "o" / "traces.h5").exists()
    bad = runner.invoke(app, ["eval", "--scenario", "moon", "--policy", "baseline"])
    assert bad.exit_code == 2
    assert "choose all or one of flat" in bad.output and "Traceback" not in bad.output
    bad = runner.invoke(app, ["eval", "--scenario", "flat", "--policy", str(tmp_path / "nope")])
    assert bad.exit_code == 2 and "baseline" in bad.output
    bad = runner.invoke(
        app, ["eval", "--scenario", "flat", "--policy", "baseline", "--set", "lead_m=-1"]
    )
    assert bad.exit_code == 2 and "lead_m" in bad.output
