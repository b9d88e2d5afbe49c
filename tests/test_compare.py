"""``mela eval`` with several policies: labels, groups and the side-by-side comparison."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from melacli.cli.app import app
from melacli.errors import MelaError
from melacli.eval.compare import compare, group_of, policy_label
from melacli.eval.policies import expand_policy_specs


def test_policy_labels_are_short_and_unique() -> None:
    taken: set[str] = set()
    assert policy_label("runs/co-A/", taken) == "co-A"
    assert policy_label("x/co-A", taken) == "co-A-2"
    assert policy_label("exports/mela.onnx", taken) == "mela"
    assert policy_label("weird name!", taken) == "weird_name_"
    # a run's snapshots are named by their run and sample count
    assert policy_label("runs/co-A/snapshots/policy-25000.pt", taken) == "co-A-25000"
    assert policy_label("runs/co-B/snapshots/policy-25000.pt", taken) == "co-B-25000"


def test_policy_patterns_expand_in_natural_order(tmp_path) -> None:
    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    for n in (100000, 25000, 50000):
        (snaps / f"policy-{n}.pt").write_bytes(b"")
    got = expand_policy_specs(["mela", str(snaps / "*.pt"), "runs/x"])
    assert got == [
        "mela",
        *(str(snaps / f"policy-{n}.pt") for n in (25000, 50000, 100000)),
        "runs/x",  # not a pattern: kept as given (load_any_policy judges it)
    ]
    with pytest.raises(MelaError, match=r"--policy: the pattern .*nothing\*.pt' matches no file"):
        expand_policy_specs([str(tmp_path / "nothing*.pt")])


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
    assert c["scenarios"]["flat"]["best"] == ["m0"]
    tie = compare([("a", _summary("mela", 0.5, 0.3)), ("b", _summary("mela", 0.5, 0.2))])
    assert tie["scenarios"]["flat"]["best"] == ["a", "b"]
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


def test_eval_of_a_runs_snapshots_by_pattern_names_the_most_successful(
    tmp_path, wide_console
) -> None:
    from melacli import policies

    snaps = tmp_path / "run" / "snapshots"
    snaps.mkdir(parents=True)
    for n in (20, 3):  # the same policy twice: the same episodes, so a tie
        shutil.copy(policies.shipped_path("trotting"), snaps / f"policy-{n}.pt")
    out = tmp_path / "cmp"
    r = CliRunner().invoke(
        app,
        [
            "eval", "--scenario", "flat", "--policy", str(snaps / "*.pt"),
            "--episodes", "1", "--set", "episode_s=1", "--out", str(out),
        ],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    c = json.loads((out / "comparison.json").read_text())
    assert list(c["policies"]) == ["run-3", "run-20"]  # natural order of the sample counts
    flat = c["scenarios"]["flat"]
    assert flat["policies"]["run-3"] == flat["policies"]["run-20"]
    assert flat["best"] == ["run-3", "run-20"]
    assert "most successful on flat" in r.output and "run-3, run-20" in r.output
