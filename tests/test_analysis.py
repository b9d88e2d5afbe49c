"""Analyses (t-SNE, gating, spectrum) on short rollouts of tiny random policies; labelling rules
on hand-made states; the documented HDF5 layouts."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from helpers_runs import make_run
from typer.testing import CliRunner

from melacli import __version__
from melacli.analysis import gating, spectrum, tsne
from melacli.analysis import skills as S
from melacli.analysis.h5 import SCHEMA_VERSION, dataset_keys, write_h5
from melacli.analysis.rollout import Scenario, Traces, policy_outputs, read_traces, rollout
from melacli.errors import MelaError
from melacli.export import load_source

SHORT = Scenario(episodes=2, seconds=2.0, push_at_s=1.0, push_s=0.12, seed=3)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    fr = make_run(root / "fr", "expert", "fall-recovery", seed=1)
    tr = make_run(root / "tr", "expert", "trotting", seed=2)
    init = {"fall_recovery": str(fr), "trotting": str(tr / "policy.pt")}
    return {
        "fall-recovery": fr,
        "trotting": tr,
        "mela": make_run(root / "mela", "mela", "cotrain", seed=3, init=init),
        "moe": make_run(root / "moe", "moe", "cotrain", seed=4, init=init),
    }


# ------------------------------------------------------------------------------- labelling
def _state(g: tuple, v: tuple = (0.0, 0.0, 0.0), w: float = 0.0, h: float = 0.48) -> tuple:
    gv = np.array(g, float)
    return gv / np.linalg.norm(gv), np.array(v, float), w, h


CASES = {
    "back_righting": _state((0.1, 0.2, 0.97), h=0.2),  # upside down
    "lateral_rolling": _state((0.0, 0.95, -0.3), h=0.2),  # on the left side
    "posture_control": _state((0.0, 0.0, -1.0), h=0.25),  # upright but low
    "standing_balance": _state((0.02, 0.0, -1.0), v=(0.03, 0.02, 0.0), w=0.1),
    "turning_left": _state((0.0, 0.0, -1.0), v=(0.1, 0.0, 0.0), w=0.8),
    "turning_right": _state((0.0, 0.0, -1.0), v=(0.0, 0.0, 0.0), w=-0.6),
    "small_step_trotting": _state((0.0, 0.0, -1.0), v=(0.12, 0.0, 0.0), w=0.05),
    "large_step_trotting": _state((0.0, 0.0, -1.0), v=(0.35, 0.05, 0.0), w=-0.1),
}


def test_skill_labels_on_hand_made_states() -> None:
    names = list(CASES)
    g, v, w, h = (np.array([CASES[n][i] for n in names]) for i in range(4))
    labels = S.label_skills(g, v, w, h)
    assert [S.SKILLS[i] for i in labels] == names
    assert list(S.modes_of(labels)) == [0, 0, 0, 1, 2, 2, 3, 3]


def test_skill_rule_order_and_thresholds() -> None:
    up = np.array([[0.0, 0.0, -1.0]])
    # upside down wins over speed; a tilt of 40 deg is posture control even when moving
    assert S.label_skills([[0.0, 0.0, 1.0]], [[1.0, 0, 0]], [1.0])[0] == 0
    tilt40 = [[np.sin(np.radians(40)), 0.0, -np.cos(np.radians(40))]]
    assert S.label_skills(tilt40, [[0.3, 0, 0]], [0.0])[0] == 2
    # unknown height (None or NaN) skips the height rule
    assert S.label_skills(up, [[0.0, 0, 0]], [0.0], None)[0] == 3
    assert S.label_skills(up, [[0.0, 0, 0]], [0.0], [np.nan])[0] == 3
    # exactly at the thresholds
    assert S.label_skills(up, [[S.LARGE_STEP_SPEED_M_S, 0, 0]], [0.0])[0] == 7
    assert S.label_skills(up, [[0.0, 0, 0]], [S.TURN_RATE_RAD_S + 1e-6])[0] == 4


def test_labels_from_observations_use_world_yaw_rate() -> None:
    obs = np.zeros((2, 25), np.float32)
    obs[:, 12:15] = [0.0, 0.0, -1.0]
    obs[0, 15:18] = [0.0, 0.0, 0.9]  # body z rate, upright: turning left
    obs[1, 18:21] = [0.4, 0.0, 0.0]
    assert list(S.label_observations(obs)) == [4, 7]
    np.testing.assert_allclose(S.yaw_rate_world(obs[:, 12:15], obs[:, 15:18]), [0.9, 0.0])


def test_stride_mean_by_hand_and_within_episodes() -> None:
    # 25 Hz, 0.6 s -> 15 steps centred (7 each side), cut at the episode's ends
    w = np.array([1.0, 2.0, 3.0, 10.0, 20.0])
    ep = np.array([0, 0, 0, 1, 1])
    np.testing.assert_allclose(S.stride_mean(w, ep, 25.0), [2.0, 2.0, 2.0, 15.0, 15.0])
    np.testing.assert_allclose(S.stride_mean(w, ep, 25.0, window_s=0.12), [1.5, 2.0, 2.5, 15, 15])
    np.testing.assert_allclose(S.stride_mean(w, ep, 25.0, window_s=0.0), w)


def test_a_trot_swinging_its_heading_is_not_turning() -> None:
    """The trot's stride-to-stride yaw swing (+-0.6 rad/s, 0.6 s period) at 0.35 m/s is large-
    step trotting, a steady 0.5 rad/s turn is turning left: the rollouts label on the yaw rate
    averaged over one gait period (per step, half the swing's steps read as turns)."""
    from melacli.analysis.rollout import Traces

    t = np.arange(100) / 25.0
    swing = 0.6 * np.sin(2 * np.pi * t / 0.6)
    n = len(t) * 2

    def traces(yaw_rate: np.ndarray) -> Traces:
        z = np.zeros((n, 12))
        return Traces(
            obs=np.zeros((n, 25), np.float32),
            episode=np.repeat([0, 1], len(t)),
            time_s=np.tile(t, 2),
            gravity=np.tile([0.0, 0.0, -1.0], (n, 1)),
            lin_vel=np.tile([0.35, 0.0, 0.0], (n, 1)),
            yaw_rate=yaw_rate,
            height=np.full(n, 0.48),
            joint_pos=z,
            reference=z,
            action=z,
            disturbance=np.zeros(n, bool),
        )

    labels = traces(np.r_[swing, np.full(len(t), 0.5)]).skills()
    per_step = S.label_skills(
        np.tile([0.0, 0.0, -1.0], (n, 1)), [[0.35, 0, 0]] * n, np.r_[swing, swing]
    )
    inner = slice(7, len(t) - 7)  # full windows; at an episode's ends the window is cut
    assert (labels[inner] == 7).all() and (labels[len(t) :] == 4).all()
    assert 0.3 < np.isin(per_step, (4, 5)).mean() < 0.7


def test_segments_split_at_episode_changes() -> None:
    segs = S.segments(np.array([1, 1, 2, 2, 2, 2]), np.array([0, 0, 0, 0, 1, 1]))
    assert segs.tolist() == [[0, 2, 1], [2, 4, 2], [4, 6, 2]]


def test_activation_matrix_top_two() -> None:
    gate = np.array([[0.7, 0.2, 0.1], [0.5, 0.1, 0.4], [0.1, 0.1, 0.8]])
    mat, counts, top2 = gating.activation_matrix(gate, np.array([0, 0, 2]), 4)
    np.testing.assert_allclose(mat[0], [0.6, 0.15, 0.25])
    assert np.isnan(mat[1]).all() and counts.tolist() == [2, 0, 1, 0]
    assert top2.tolist() == [[0, 2], [-1, -1], [2, 0], [-1, -1]]
    lead, both = gating.dominant_experts(top2, 3)
    assert lead.tolist() == [True, False, True] and both.tolist() == [True, False, True]
    lead, both = gating.dominant_experts(np.array([[1, 0], [1, 2], [-1, -1]]), 4)
    assert lead.tolist() == [False, True, False, False]
    assert both.tolist() == [True, True, True, False]


# -------------------------------------------------------------------------------- rollouts
@pytest.fixture(scope="module")
def mela_traces(runs: dict[str, Path]) -> Traces:
    return rollout(load_source(runs["mela"]), SHORT)


def test_rollout_and_policy_outputs(runs: dict[str, Path], mela_traces: Traces) -> None:
    tr = mela_traces
    assert len(tr) == 2 * 50 and set(np.unique(tr.episode)) == {0, 1}
    assert tr.disturbance.sum() == 2 * 3  # 0.12 s at 25 Hz, each episode
    assert np.isfinite(tr.reference).all() and np.isfinite(tr.height).all()
    out = policy_outputs(load_source(runs["mela"]), tr.obs)
    assert out.gate.shape == (100, 4) and out.experts.shape == (4, 100, 12)
    np.testing.assert_allclose(out.synthesised, tr.action, atol=1e-6)
    assert set(out.pretrained) == {"fall_recovery", "trotting"} and not out.notes


def _check_layout(path: Path, schema: dict[str, str], name: str) -> dict:
    assert dataset_keys(path) == set(schema)
    with h5py.File(path, "r") as f:
        assert f.attrs["schema"] == name and f.attrs["schema_version"] == SCHEMA_VERSION
        assert f.attrs["mela_version"] == __version__
        cfg = json.loads(f.attrs["config"])
        for key in schema:
            assert f[key].attrs["doc"] == schema[key]
    return cfg


@pytest.mark.parametrize("arch", ["mela", "moe"])
def test_gating_writes_documented_layout(runs: dict[str, Path], tmp_path: Path, arch: str) -> None:
    paths = gating.analyze(runs[arch], tmp_path, SHORT)
    assert [p.name for p in paths] == [
        "gating.h5",
        "gating_matrix.png",
        "gating_timeseries.png",
        "gating_disturbance.png",
    ]
    cfg = _check_layout(paths[0], gating.SCHEMA, "gating")
    assert cfg["scenario"]["episodes"] == 2 and cfg["source"]["arch"] == arch
    assert cfg["skill_rules"]["TURN_RATE_RAD_S"] == S.TURN_RATE_RAD_S
    with h5py.File(paths[0], "r") as f:
        assert f["activation/matrix"].shape == (8, 4) and f["activation/top2"].shape == (8, 2)
        top2 = f["activation/top2"][()]
        assert f["activation/dominant"][()].tolist() == [i in top2[:, 0] for i in range(4)]
        assert f["activation/in_top2"][()].tolist() == [i in top2 for i in range(4)]
        assert f["skills/counts"][()].sum() == 100 and f["timeseries/gate"].shape == (100, 4)
        w = f["disturbance/time_s"].shape[0]  # 1 s before the push to the episode end
        assert w == 50 and f["disturbance/expert_actions"].shape == (4, w, 12)
        assert set(f["disturbance/phase"][()]) == {0, 1, 2}


def test_tsne_writes_documented_layout(runs: dict[str, Path], tmp_path: Path) -> None:
    opts = tsne.TsneOptions(max_samples=80, perplexity=10, seed=1)
    seen: list[tuple[str, int, int]] = []
    sc = Scenario(episodes=2, seconds=3.0, poses=("supine", "stand"), seed=3)
    paths = tsne.analyze(runs["mela"], tmp_path, sc, None, opts, True, lambda *a: seen.append(a))
    assert [p.name for p in paths] == ["tsne.h5", "tsne_gate.png", "tsne_actions.png"]
    cfg = _check_layout(paths[0], tsne.SCHEMA, "tsne")
    assert cfg["tsne"]["max_samples"] == 80
    with h5py.File(paths[0], "r") as f:
        assert f["gate/embedding"].shape == (80, 2) and f["gate/weights"].shape == (80, 4)
        names = [s.decode() for s in f["actions/source_names"][()]]
        assert names[:2] == ["pre-trained fall recovery", "pre-trained trotting"]
        assert names[-1] == "synthesised" and len(names) == 2 + 4 + 1
        k = f["actions/fall_recovery/embedding"].shape[0]
        assert 0 < k <= 80 and k % len(names) == 0
        np.testing.assert_array_equal(
            np.argmax(f["gate/weights"][()], 1), f["gate/dominant_expert"][()]
        )
        emb = f["gate/embedding"][()]
    assert any(s == "t-SNE gate" and d == t for s, d, t in seen)
    again = tsne.embed(np.asarray(h5py.File(paths[0])["gate/weights"][()]), opts)
    np.testing.assert_allclose(again, emb)  # seeded


def test_expert_policies_need_a_gate(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(MelaError, match=r"needs a gated policy \(mela or moe\)"):
        gating.analyze(runs["trotting"], tmp_path, SHORT)
    with pytest.raises(MelaError, match=r"needs a gated policy \(mela or moe\)"):
        tsne.analyze(runs["fall-recovery"], tmp_path, SHORT)


def test_spectrum_of_an_expert(runs: dict[str, Path], tmp_path: Path) -> None:
    sc = Scenario(episodes=1, seconds=3.0, push_n=0.0)
    paths = spectrum.analyze(runs["trotting"], tmp_path, sc, nperseg=32)
    _check_layout(paths[0], spectrum.SCHEMA, "spectrum")
    with h5py.File(paths[0], "r") as f:
        assert f.attrs["filter_cutoff_hz"] == 5.0
        assert f["freq_hz"][-1] == 12.5 and f["reference/psd"].shape == (12, 17)
        assert np.isfinite(f["summary/share_below_cutoff"][()]).all()


def test_spectrum_finds_a_sine() -> None:
    t = np.arange(300) / 25.0
    x = np.tile(0.3 * np.sin(2 * np.pi * 1.5625 * t)[:, None], (1, 12)) + 0.7
    n = len(t)
    tr = Traces(
        obs=np.zeros((n, 25), np.float32), episode=np.repeat([0, 1], n // 2), time_s=t,
        gravity=np.tile([0.0, 0.0, -1.0], (n, 1)), lin_vel=np.zeros((n, 3)),
        yaw_rate=np.zeros(n), height=np.full(n, np.nan), joint_pos=x, reference=x,
        action=np.full((n, 12), np.nan), disturbance=np.zeros(n, bool),
    )  # fmt: skip
    d = spectrum.compute(tr, cutoff_hz=5.0, nperseg=64)
    np.testing.assert_allclose(d["reference"]["psd_normalised"].max(1), 1.0)
    np.testing.assert_allclose(d["summary"]["dominant_hz"][1], 1.5625)
    assert np.isnan(d["action"]["psd"]).all()  # not recorded
    assert d["reference"]["psd"][:, 0].max() < 1e-6 * d["reference"]["psd"].max()  # no DC


def test_traces_from_an_eval_file(runs: dict[str, Path], mela_traces: Traces, tmp_path: Path):
    f = tmp_path / "eval.h5"
    with h5py.File(f, "w") as h:
        h.attrs["policy_hz"] = 25.0
        for ep in range(2):
            g = h.create_group(f"episodes/{ep}")
            sel = mela_traces.episode == ep
            g["obs"] = mela_traces.obs[sel]
            g["base_height"] = mela_traces.height[sel]
    tr = read_traces(f)
    assert len(tr) == 100 and set(np.unique(tr.episode)) == {0, 1}
    paths = gating.analyze(runs["mela"], tmp_path / "out", traces_file=f, plots=False)
    cfg = _check_layout(paths[0], gating.SCHEMA, "gating")
    assert cfg["scenario"] is None and cfg["traces"]["file"] == str(f.resolve())
    with pytest.raises(MelaError, match="no group with an 'obs'"):
        empty = tmp_path / "empty.h5"
        h5py.File(empty, "w").close()
        read_traces(empty)


def test_traces_in_the_mela_eval_layout(runs: dict[str, Path], tmp_path: Path) -> None:
    """/<scenario>/episode_NNNN with state datasets and no obs (melacli.eval.results)."""
    n = 40
    rng = np.random.default_rng(0)
    gate = rng.dirichlet(np.ones(4), n)
    f = tmp_path / "traces.h5"
    with h5py.File(f, "w") as h:
        e = h.create_group("flat/episode_0000")
        e.attrs["disturbance_s"] = 0.8
        e["time"] = (np.arange(n) + 1) * 0.04
        e["base_quat"] = np.tile([np.cos(0.3), 0.0, 0.0, np.sin(0.3)], (n, 1))  # yaw 0.6 rad
        e["base_pos"] = np.zeros((n, 3))
        e["base_lin_vel"] = np.tile([np.cos(0.6) * 0.3, np.sin(0.6) * 0.3, 0.0], (n, 1))
        e["base_ang_vel"] = np.zeros((n, 3))
        e["joint_pos"] = np.zeros((n, 12))
        e["height"] = np.full(n, 0.47)
        e["yaw_rate"] = np.zeros(n)
        e["goal"] = np.tile([1.0, 0.0], (n, 1))
        e["gate"] = gate
    tr = read_traces(f)
    assert len(tr) == n and tr.notes and tr.disturbance.sum() == 1
    np.testing.assert_allclose(tr.gravity, np.tile([0, 0, -1.0], (n, 1)), atol=1e-6)
    np.testing.assert_allclose(tr.lin_vel[:, 0], 0.3, atol=1e-6)  # heading frame
    np.testing.assert_allclose(tr.obs[0, 23:25], [np.cos(0.6), -np.sin(0.6)], atol=1e-6)
    assert set(tr.skills()) == {7}  # large-step trotting at 0.3 m/s
    paths = gating.analyze(runs["mela"], tmp_path / "out", traces_file=f, plots=False)
    with h5py.File(paths[0], "r") as h:
        np.testing.assert_allclose(h["timeseries/gate"][()], gate)  # recorded, not recomputed


def test_h5_writer_enforces_the_schema_and_is_atomic(tmp_path: Path) -> None:
    p = tmp_path / "a.h5"
    write_h5(p, "x", {"g": {"a": np.arange(3)}}, {"g/a": "(3,)"}, {"k": 1})
    with pytest.raises(ValueError, match="differ from the schema"):
        write_h5(p, "x", {"g": {"b": 1}}, {"g/a": "(3,)"}, {})
    assert sorted(q.name for q in tmp_path.iterdir()) == ["a.h5"]
    assert dataset_keys(p) == {"g/a"}


def test_cli_export_and_analyze(runs: dict[str, Path], tmp_path: Path) -> None:
    import typer

    from melacli.cli.analysis import register

    app = typer.Typer()
    register(app)
    r = CliRunner().invoke(app, ["export", str(runs["moe"]), "--format", "npz",
                                 "--out", str(tmp_path / "p.npz")])  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "parity" in r.output and (tmp_path / "p.npz.json").exists()
    r = CliRunner().invoke(app, ["analyze", "gating", str(runs["trotting"])])
    assert r.exit_code == 2 and "needs a gated policy" in r.output
    args = ["--episodes", "1", "--seconds", "1", "--out", str(tmp_path), "--no-plots"]
    r = CliRunner().invoke(app, ["analyze", "spectrum", str(runs["mela"]), *args])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "spectrum.h5").exists() and not (tmp_path / "spectrum.png").exists()
