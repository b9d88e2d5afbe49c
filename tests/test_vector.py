"""VectorEnv: the reference path bitwise equal to LocomotionEnv.step, thread-count invariant,
same-step autoreset (the batch path against the reference: tests/test_batch.py)."""

from __future__ import annotations

import numpy as np
import pytest

from melacli.env.locomotion import LocomotionEnv
from melacli.env.procvec import ProcVectorEnv
from melacli.env.vector import VectorEnv
from melacli.errors import MelaError

SHORT = {"episode_s": 1.0}  # 25 policy steps: several truncations in 100 steps


def _actions(n_steps: int, n_envs: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.0, 1.0, (n_steps, n_envs, 12)).astype(np.float32)


def _reference(task: str, config: dict, seed: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    """One LocomotionEnv stepped by hand with autoreset in the same step."""
    env = LocomotionEnv(task, config)
    obs, _ = env.reset(seed=seed)
    out: dict[str, list] = {k: [] for k in ("obs", "final", "reward", "term", "trunc")}
    for a in actions:
        o, r, te, tr, _ = env.step(a)
        out["final"].append(o)
        if te or tr:
            o, _ = env.reset()
        out["obs"].append(o)
        out["reward"].append(r)
        out["term"].append(te)
        out["trunc"].append(tr)
    env.close()
    return {k: np.array(v) for k, v in out.items()}


def _run(venv: VectorEnv, actions: np.ndarray) -> dict[str, np.ndarray]:
    obs0, _ = venv.reset()
    out: dict[str, list] = {k: [] for k in ("obs", "final", "reward", "term", "trunc", "len")}
    for a in actions:
        o, r, te, tr, info = venv.step(a)
        out["obs"].append(o)
        out["final"].append(info["final_obs"])
        out["reward"].append(r)
        out["term"].append(te)
        out["trunc"].append(tr)
        out["len"].append(info["episode_length"])
    res = {k: np.array(v) for k, v in out.items()}
    res["obs0"] = obs0
    return res


@pytest.mark.parametrize("task", ["trotting", "fall-recovery"])
def test_one_env_equals_locomotion_env_bitwise(task: str) -> None:
    acts = _actions(100, 1)
    ref = _reference(task, SHORT, 7, acts[:, 0])
    with VectorEnv(task, 1, SHORT, seed=7, path="reference") as venv:
        got = _run(venv, acts)
    assert (ref["term"] | ref["trunc"]).sum() >= 3  # autoreset exercised
    np.testing.assert_array_equal(got["obs"][:, 0], ref["obs"])
    np.testing.assert_array_equal(got["final"][:, 0], ref["final"])
    np.testing.assert_array_equal(got["reward"][:, 0], ref["reward"])
    np.testing.assert_array_equal(got["term"][:, 0], ref["term"])
    np.testing.assert_array_equal(got["trunc"][:, 0], ref["trunc"])


@pytest.mark.parametrize("path", ["batch", "reference"])
def test_thread_count_does_not_change_results(path: str) -> None:
    acts = _actions(40, 5)
    runs = []
    for n_threads in (1, 2, 3):
        with VectorEnv(
            "target-following", 5, SHORT, n_threads=n_threads, seed=3, path=path
        ) as venv:
            runs.append(_run(venv, acts))
    for other in runs[1:]:
        for k in runs[0]:
            np.testing.assert_array_equal(other[k], runs[0][k], err_msg=k)


def test_env_i_is_seeded_with_seed_plus_i() -> None:
    acts = _actions(30, 3)
    with VectorEnv("trotting", 3, SHORT, n_threads=2, seed=11, path="reference") as venv:
        got = _run(venv, acts)
    for i in range(3):
        ref = _reference("trotting", SHORT, 11 + i, acts[:, i])
        np.testing.assert_array_equal(got["obs"][:, i], ref["obs"])
        np.testing.assert_array_equal(got["reward"][:, i], ref["reward"])
    assert not np.array_equal(got["obs0"][0], got["obs0"][1])


def test_same_seed_same_trajectories_and_reseed() -> None:
    acts = _actions(10, 2)
    with VectorEnv("trotting", 2, seed=5) as a, VectorEnv("trotting", 2, seed=5) as b:
        ra, rb = _run(a, acts), _run(b, acts)
        for k in ra:
            np.testing.assert_array_equal(ra[k], rb[k])
        # a later reset() continues the generators; reset(seed=5) starts them again
        o_next, _ = a.reset()
        assert not np.array_equal(o_next, ra["obs0"])
        o_again, _ = a.reset(seed=5)
        np.testing.assert_array_equal(o_again, ra["obs0"])
    with VectorEnv("trotting", 2, seed=6) as c:
        assert not np.array_equal(c.reset()[0], ra["obs0"])


def test_autoreset_in_the_same_step() -> None:
    cfg = {"episode_s": 0.2, "terminate_on_body_contact": False, "terminate_on_tilt": False}
    acts = np.zeros((5, 2, 12), dtype=np.float32)
    with VectorEnv("trotting", 2, cfg, seed=0) as venv:
        venv.reset()
        total = np.zeros(2)
        for k in range(5):
            obs, reward, term, trunc, info = venv.step(acts[k])
            total += reward
            if k < 4:
                assert not info["done"].any()
                np.testing.assert_array_equal(info["final_obs"], obs)
                assert (info["episode_length"] == k + 1).all()
        # time limit (5 steps): truncated, not terminated, reset at once
        assert trunc.all() and not term.any() and info["done"].all()
        assert (info["episode_length"] == 5).all()
        np.testing.assert_allclose(info["episode_return"], total, rtol=1e-12)
        assert (reward > 0).all()
        assert not np.array_equal(info["final_obs"], obs)
        assert all(p == "gait" for p in info["reset_pose"])
        # obs is the first observation of the new episode, final_obs the last of the old
        ref = LocomotionEnv("trotting", cfg)
        ref.reset(seed=0)
        last = None
        for k in range(5):
            last, *_ = ref.step(acts[k, 0])
        first, _ = ref.reset()
        np.testing.assert_array_equal(info["final_obs"][0], last)
        np.testing.assert_array_equal(obs[0], first)
        # the next step counts from 1 again
        _, _, _, _, info = venv.step(acts[0])
        assert (info["episode_length"] == 1).all()


def test_shapes_and_dtypes() -> None:
    with VectorEnv("target-following", 3, n_threads=2) as venv:
        obs, info = venv.reset()
        assert obs.shape == (3, 25) and obs.dtype == np.float32
        assert info["goal"].shape == (3, 2) and len(info["pose"]) == 3
        obs, r, te, tr, info = venv.step(np.zeros((3, 12), dtype=np.float32))
        assert obs.shape == (3, 25) and obs.dtype == np.float32
        assert r.shape == te.shape == tr.shape == (3,)
        assert te.dtype == tr.dtype == bool
        assert info["final_obs"].shape == (3, 25)
        assert set(info["reward_terms"]) == set(venv.envs[0].weights)
        assert all(v.shape == (3,) for v in info["reward_terms"].values())
        assert venv.action_space.shape == (3, 12)
        assert venv.observation_space.shape == (3, 25)
        with pytest.raises(MelaError, match="shape"):
            venv.step(np.zeros((2, 12)))
    with pytest.raises(MelaError, match="reset"):
        VectorEnv("trotting", 1).step(np.zeros((1, 12)))
    with pytest.raises(MelaError, match="n_envs"):
        VectorEnv("trotting", 0)


def test_get_state_set_state_continues_exactly() -> None:
    acts = _actions(20, 2)
    with (
        VectorEnv("target-following", 2, SHORT, seed=2) as a,
        VectorEnv("target-following", 2, SHORT, seed=9) as b,
    ):
        a.reset()
        for k in range(10):
            a.step(acts[k])
        state = a.get_state()
        after = [a.step(acts[k]) for k in range(10, 20)]
        obs = b.set_state(state)
        np.testing.assert_array_equal(obs, state["obs"])
        again = [b.step(acts[k]) for k in range(10, 20)]
    for x, y in zip(after, again):
        for u, v in zip(x[:4], y[:4]):
            np.testing.assert_array_equal(u, v)
        np.testing.assert_array_equal(x[4]["final_obs"], y[4]["final_obs"])
        np.testing.assert_array_equal(x[4]["episode_return"], y[4]["episode_return"])


def test_bench_env_rows() -> None:
    """Smoke test of melacli.bench.env (no timing asserted)."""
    from melacli.bench.env import bench_env

    rows = bench_env(n_envs=2, repeats=1, seconds=0.02)
    names = {r["name"] for r in rows}
    assert {
        "raw mj_step",
        "raw rollout",
        "LocomotionEnv.step",
        "VectorEnv reference",
        "VectorEnv batch",
    } <= names
    keys = {"name", "threads", "n_envs", "steps_per_s", "steps_per_cpu_s", "ratio", "target"}
    for r in rows:
        assert keys <= set(r)
        assert np.isfinite(r["ratio"])  # overheads may come out negative on tiny timings
        if r["steps_per_s"] is not None:
            assert r["steps_per_s"] > 0 and r["ratio"] > 0


# ------------------------------------------------------------------------- worker processes
def test_worker_processes_equal_the_in_process_batch_bitwise() -> None:
    """ProcVectorEnv (1 and 3 workers, uneven chunks) steps exactly as VectorEnv, autoreset,
    infos and all; its snapshots restore into a VectorEnv and back."""
    acts = _actions(60, 5)
    with VectorEnv("target-following", 5, SHORT, seed=3) as venv:
        ref = _run(venv, acts)
    for workers in (1, 3):
        with ProcVectorEnv("target-following", 5, SHORT, n_workers=workers, seed=3) as penv:
            got = _run(penv, acts)
        assert (ref["term"] | ref["trunc"]).sum() >= 5
        for k in ref:
            np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{workers} workers: {k}")


def test_worker_process_infos_and_state_round_trip() -> None:
    acts = _actions(30, 4, seed=5)
    with (
        VectorEnv("fall-recovery", 4, SHORT, seed=11) as venv,
        ProcVectorEnv("fall-recovery", 4, SHORT, n_workers=2, seed=11) as penv,
    ):
        assert penv.reward_names == venv.reward_names
        assert penv.observation_space == venv.observation_space
        oa, ia = venv.reset()
        ob, ib = penv.reset()
        np.testing.assert_array_equal(oa, ob)
        assert ia["pose"] == ib["pose"]
        for a in acts[:20]:
            ra, rb = venv.step(a), penv.step(a)
        for k, v in ra[4].items():
            if isinstance(v, dict):
                for term in v:
                    np.testing.assert_array_equal(rb[4][k][term], v[term], err_msg=term)
            elif isinstance(v, list):
                assert rb[4][k] == v
            else:
                np.testing.assert_array_equal(rb[4][k], v, err_msg=k)
        # a worker snapshot continues exactly in the in-process batch, and the other way
        snap = penv.get_state()
        np.testing.assert_array_equal(venv.set_state(snap), snap["obs"])
        for a in acts[20:25]:
            np.testing.assert_array_equal(venv.step(a)[0], penv.step(a)[0])
        penv.set_state(venv.get_state())
        for a in acts[25:]:
            np.testing.assert_array_equal(venv.step(a)[1], penv.step(a)[1])


def test_worker_process_errors_are_clear_and_close_is_idempotent() -> None:
    penv = ProcVectorEnv("trotting", 2, SHORT, n_workers=2, seed=0)
    with pytest.raises(MelaError, match="reset"):
        penv.step(np.zeros((2, 12), np.float32))
    penv.reset()
    with pytest.raises(MelaError, match=r"actions: shape \(3, 12\)"):
        penv.step(np.zeros((3, 12), np.float32))
    with pytest.raises(MelaError, match="1 envs, this batch has 2"):
        penv.set_state({"envs": [{}], "episode_return": [0], "episode_length": [0], "obs": []})
    bad = penv.get_state()
    bad["envs"][1] = {"physics": "not a state"}
    with pytest.raises(RuntimeError, match="env worker failed"):
        penv.set_state(bad)
    procs = list(penv._procs)
    penv.close()
    penv.close()
    assert all(not p.is_alive() for p in procs)
    with pytest.raises(MelaError, match="after close"):
        penv.step(np.zeros((2, 12), np.float32))


def test_an_unguarded_script_gets_a_clear_message(tmp_path) -> None:
    """Spawned workers re-import the main script; one without a main guard fails clearly."""
    import subprocess
    import sys

    script = tmp_path / "train.py"
    script.write_text(
        "from melacli.env.procvec import ProcVectorEnv\nProcVectorEnv('trotting', 2, n_workers=1)\n"
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode != 0
    assert "if __name__ == '__main__':" in out.stderr
    assert "train.env_processes=0" in out.stderr


def test_shared_memory_and_pipe_steps_are_identical() -> None:
    """ipc="shm" (default) and ipc="pipe" give the same answers, autoresets and infos too."""
    acts = _actions(50, 5, seed=4)
    with (
        ProcVectorEnv("fall-recovery", 5, SHORT, n_workers=2, seed=2, ipc="shm") as a,
        ProcVectorEnv("fall-recovery", 5, SHORT, n_workers=2, seed=2, ipc="pipe") as b,
    ):
        a.reset()
        b.reset()
        resets = 0
        for act in acts:
            ra, rb = a.step(act), b.step(act)
            for u, v in zip(ra[:4], rb[:4]):
                np.testing.assert_array_equal(u, v)
            assert set(ra[4]) == set(rb[4])
            for k, v in rb[4].items():
                if isinstance(v, dict):
                    assert list(ra[4][k]) == list(v)
                    for term in v:
                        np.testing.assert_array_equal(ra[4][k][term], v[term], err_msg=term)
                elif isinstance(v, list):
                    assert ra[4][k] == v
                else:
                    np.testing.assert_array_equal(ra[4][k], v, err_msg=k)
                    assert ra[4][k].dtype == v.dtype, k
            resets += int(ra[4]["done"].sum())
        assert resets >= 5
        # the answers are copies: the next step does not change them
        kept = ra[0].copy()
        a.step(acts[0])
        np.testing.assert_array_equal(ra[0], kept)


def test_a_dead_worker_is_a_clear_error_not_a_hang() -> None:
    import os
    import signal

    penv = ProcVectorEnv("trotting", 3, SHORT, n_workers=2, seed=0)
    try:
        penv.reset()
        penv.step(np.zeros((3, 12), np.float32))
        victim = penv._procs[1]
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(timeout=10)
        with pytest.raises(MelaError, match=r"env worker mela-env-2 exited \(code -9\)"):
            penv.step(np.zeros((3, 12), np.float32))
    finally:
        penv.close()
    assert all(not p.is_alive() for p in penv._procs)
