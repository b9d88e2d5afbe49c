"""Export round trips (onnx, torchscript, npz) on tiny random policies, parity checks, tampering."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers_runs import make_run

from melacli import export as ex
from melacli.errors import MelaError
from melacli.export import npz as ex_npz

TINY = ["sac.actor_hidden=[16,16]", "sac.gate_hidden=[8,8]"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("runs")
    return {
        "expert": make_run(root / "expert", "expert", "fall-recovery", seed=1),
        "mela": make_run(root / "mela", "mela", "cotrain", seed=2),
        "moe": make_run(root / "moe", "moe", "cotrain", seed=3),
    }


@pytest.fixture(scope="module")
def parity_obs(runs: dict[str, Path]) -> dict[str, np.ndarray]:
    """A few hundred rollout observations per policy (the CLI default is 1000)."""
    return {k: ex.rollout_observations(ex.load_source(p), 300, seed=5) for k, p in runs.items()}


def _fresh_obs(n: int = 64) -> np.ndarray:
    return np.random.default_rng(9).normal(size=(n, 25)).astype(np.float32)


def test_rollout_observations_come_from_the_env(runs: dict[str, Path]) -> None:
    src = ex.load_source(runs["mela"])
    obs = ex.rollout_observations(src, ex.PARITY_MIN_OBS, seed=0)
    assert obs.shape == (1000, 25) and obs.dtype == np.float32 and np.isfinite(obs).all()
    g = np.linalg.norm(obs[:, 12:15], axis=1)
    np.testing.assert_allclose(g, 1.0, atol=1e-4)  # unit gravity in the body frame
    assert len(np.unique(obs[:, 0])) > 900  # states vary (not a constant pose)
    again = ex.rollout_observations(src, 50, seed=0)
    np.testing.assert_array_equal(again, obs[:50])  # seeded


@pytest.mark.parametrize("fmt", ex.FORMATS)
@pytest.mark.parametrize("arch", ["expert", "mela", "moe"])
def test_round_trip(
    runs: dict[str, Path], parity_obs: dict[str, np.ndarray], tmp_path: Path, arch: str, fmt: str
) -> None:
    with_gate = arch != "expert"
    out = tmp_path / f"policy{ex.SUFFIX[fmt]}"
    f, side = ex.export_policy(runs[arch], fmt, out, with_gate=with_gate, obs=parity_obs[arch])
    assert f == out and side == out.with_name(out.name + ".json")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([f.name, side.name])
    doc = json.loads(side.read_text())
    assert doc["format"] == fmt and doc["arch"] == arch
    assert doc["parity"]["ok"] and doc["parity"]["max_abs_error"] <= 1e-5
    assert doc["parity"]["n_observations"] == 300
    assert doc["observation"]["dim"] == 25 and len(doc["action"]["low_rad"]) == 12
    assert doc["control"]["filter"]["cutoff_hz"] == 5.0 and doc["control"]["policy_hz"] == 25.0
    assert doc["source"]["policy_file"].endswith("policy.pt") and doc["mela_version"]
    if fmt == "npz":
        assert "equations" in doc and "gate" in doc["equations"] or arch == "expert"

    pol = ex.load_exported(f)
    actor = ex.load_source(runs[arch]).actor
    obs = _fresh_obs()
    ref_a, ref_g = ex.torch_reference(actor, obs)
    a, g = pol.act_and_gate(obs)
    assert a.shape == (64, 12) and np.max(np.abs(a - ref_a)) <= 1e-5
    if with_gate:
        assert g is not None and g.shape == (64, 4) and np.max(np.abs(g - ref_g)) <= 1e-5
    else:
        assert g is None
    single = pol(obs[0])
    assert single.shape == (12,) and np.allclose(single, ref_a[0], atol=1e-5)
    assert np.allclose(pol(obs[:1]), ref_a[:1], atol=1e-5)  # dynamic batch: 1 and 64


def test_default_export_checks_1000_rollout_observations(runs: dict[str, Path]) -> None:
    f, side = ex.export_policy(runs["mela"], "onnx")
    assert f == runs["mela"] / "export" / "policy.onnx"
    doc = json.loads(side.read_text())
    assert doc["parity"]["n_observations"] >= 1000 and doc["outputs"] == {
        "action": "(B, 12) tanh(mean) in [-1, 1]"
    }
    assert not ex.load_exported(f).has_gate
    res = ex.check_parity(f, n_obs=1000)  # source from the sidecar
    assert res.ok and res.n_observations == 1000


def _tamper(path: Path, fmt: str) -> None:
    """Add 0.5 to one weight of an exported MELA file in place: the first mean bias of expert 0
    (it reaches the action whatever the ReLU pattern)."""
    if fmt == "npz":
        with np.load(path) as z:
            arrs = {k: z[k] for k in z.files}
        arrs["expert_b2"][0, 0] += 0.5
        with open(path, "wb") as fh:
            np.savez(fh, **arrs)
    elif fmt == "onnx":
        import onnx
        from onnx import numpy_helper

        model = onnx.load(str(path))
        (bias,) = [t for t in model.graph.initializer if list(t.dims) == [4, 24]]
        w = numpy_helper.to_array(bias).copy()
        w[0, 0] += 0.5
        bias.CopyFrom(numpy_helper.from_array(w, bias.name))
        onnx.save(model, str(path))
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            mod = torch.jit.load(str(path))
        with torch.no_grad():
            dict(mod.named_parameters())["actor.experts.biases.2"][0, 0] += 0.5
        mod.save(str(path))


@pytest.mark.parametrize("fmt", ex.FORMATS)
def test_tampered_export_fails_parity(
    runs: dict[str, Path], parity_obs: dict[str, np.ndarray], tmp_path: Path, fmt: str
) -> None:
    obs = parity_obs["mela"]
    f, _ = ex.export_policy(runs["mela"], fmt, tmp_path / f"p{ex.SUFFIX[fmt]}", obs=obs)
    assert ex.check_parity(f, obs=obs).ok
    _tamper(f, fmt)
    with pytest.raises(MelaError, match="sha256"):  # refused before parity: the file changed
        ex.verify_export(f, obs=obs)
    side = ex.sidecar_path(f)  # without the sidecar's sha256, parity still catches it
    doc = json.loads(side.read_text())
    doc.pop("sha256")
    side.write_text(json.dumps(doc))
    res = ex.check_parity(f, obs=obs)
    assert not res.ok and res.max_abs_error > 1e-5
    with pytest.raises(MelaError, match="parity check failed"):
        ex.verify_export(f, obs=obs)


def test_failed_parity_fails_the_export_and_writes_nothing(
    runs: dict[str, Path], parity_obs: dict[str, np.ndarray], tmp_path: Path, monkeypatch
) -> None:
    real = ex.npz_arrays

    def broken(actor: torch.nn.Module, *bounds: np.ndarray) -> dict[str, np.ndarray]:
        arrs = real(actor, *bounds)
        arrs["gate_b0"] = arrs["gate_b0"] + 1.0
        return arrs

    monkeypatch.setattr(ex_npz, "npz_arrays", broken)  # where _write_npz looks it up
    with pytest.raises(MelaError, match="parity check failed"):
        ex.export_policy(runs["mela"], "npz", tmp_path / "p.npz", obs=parity_obs["mela"])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("arch", ["mela", "moe", "expert"])
def test_numpy_reference_matches_literal_equations(runs: dict[str, Path], arch: str) -> None:
    actor = ex.load_source(runs[arch]).actor
    obs = _fresh_obs(100)
    a, g = ex.numpy_forward(ex.npz_arrays(actor), obs, chunk=7)
    with torch.no_grad():
        x = torch.as_tensor(obs)
        out = actor.literal_forward(x) if arch == "mela" else actor(x)
    np.testing.assert_allclose(a, torch.tanh(out.mean).numpy(), atol=1e-5)
    if arch != "expert":
        np.testing.assert_allclose(g.sum(1), 1.0, atol=1e-12)


def test_errors(runs: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(MelaError, match="needs a gated policy"):
        ex.export_policy(runs["expert"], "onnx", tmp_path / "x.onnx", with_gate=True)
    with pytest.raises(MelaError, match="--format"):
        ex.export_policy(runs["mela"], "tflite")
    with pytest.raises(MelaError, match="no such"):
        ex.load_exported(tmp_path / "missing.onnx")
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(MelaError, match="cannot be loaded"):
        ex.load_exported(tmp_path / "junk.onnx")


def test_load_exported_unpacks_for_eval(runs: dict[str, Path], tmp_path: Path) -> None:
    f, _ = ex.export_policy(runs["mela"], "npz", tmp_path / "p.npz", obs=_fresh_obs(10))
    fn, meta = ex.load_exported(f)  # the melacli.eval.policies hook
    a, g = fn(_fresh_obs(3))
    assert a.shape == (3, 12) and g.shape == (3, 4)
    assert meta["task"] == "target-following" and meta["n_experts"] == 4


def test_load_exported_accepts_a_run_folder(runs: dict[str, Path]) -> None:
    pol = ex.load_exported(runs["moe"])
    assert pol.fmt == "torch" and pol.has_gate
    obs = _fresh_obs(5)
    np.testing.assert_allclose(
        pol(obs), ex.torch_reference(ex.load_source(runs["moe"]).actor, obs)[0]
    )
