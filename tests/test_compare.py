"""``mela eval`` with several policies: labels, groups and the side-by-side comparison."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from melacli.cli.app import app
from melacli.eval.compare import compare, group_of, policy_label


def test_policy_labels_are_short_and_unique() -> None:
    taken: set[str] = set()
    assert policy_label("runs/co-A/", taken) == "co-A"
    assert policy_label("x/co-A", taken) == "co-A-2"
    assert policy_label("exports/mela.onnx", taken) == "mela"
    assert policy_label("weird name!", taken) == "weird_name_"


def _summary(arch: str, rate: float, speed: float) -> dict:
    return {
        "policy": {"arch": arch, "n_experts": 8, "task": "target-following"},
        "scenarios": {
            "flat": {
                "success_rate": rate,
                "success_ci95": [0.0, 1.0],
                "episodes": 4,
                "metrics": {"forward_speed_m_s": {"mean": speed}},
            }
        },
    }


def test_compare_pools_groups_with_mean_and_sample_sd() -> None:
    c = compare(
        [
            ("m0", _summary("mela", 1.0, 0.30)),
            ("m1", _summary("mela", 0.5, 0.20)),
            ("e0", _summary("moe", 0.25, 0.10)),
        ]
    )
    assert c["groups"] == {
        "mela-8/target-following": ["m0", "m1"],
        "moe-8/target-following": ["e0"],
    }
    g = c["scenarios"]["flat"]["groups"]["mela-8/target-following"]
    assert g["success_rate"]["mean"] == pytest.approx(0.75)
    assert g["success_rate"]["sd"] == pytest.approx(0.3535534, rel=1e-6)  # sample sd of 1, .5
    assert g["metrics"]["forward_speed_m_s"]["mean"] == pytest.approx(0.25)
    assert c["scenarios"]["flat"]["groups"]["moe-8/target-following"]["success_rate"]["sd"] == 0
    assert group_of({"arch": "expert", "n_experts": 0, "task": "trotting"}) == "expert/trotting"


def test_eval_with_two_policies_writes_each_and_one_comparison(tmp_path, wide_console) -> None:
    out = tmp_path / "cmp"
    r = CliRunner().invoke(
        app,
        [
            "eval", "--scenario", "flat", "--policy", "trotting", "--policy", "baseline",
            "--episodes", "1", "--set", "episode_s=1", "--out", str(out),
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "side by side" in r.output
    c = json.loads((out / "comparison.json").read_text())
    assert set(c["scenarios"]["flat"]["policies"]) == {"trotting", "baseline"}
    for label in ("trotting", "baseline"):
        s = json.loads((out / label / "summary.json").read_text())
        assert (
            c["scenarios"]["flat"]["policies"][label]["success_rate"]
            == (s["scenarios"]["flat"]["success_rate"])
        )
