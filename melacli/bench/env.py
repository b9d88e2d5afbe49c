"""Environment speed: policy steps per second of raw MuJoCo, LocomotionEnv and VectorEnv.

One policy step is ``n_substeps`` (40) physics steps of 1 ms. Every configuration runs on the
same compiled model under random actions, from the task's reset states, so the contact load is
the env's. Configurations are interleaved within each repeat (so load from other processes hits
them alike) and the median over repeats is reported. ``cpu`` is process CPU time over wall time:
near 2 on two free cores; a 2-thread row with ``cpu`` near 1 means the machine was busy.
Steps per CPU second are reported too: on a shared machine they move less than wall rates.

Rows (see :func:`bench_env`):

- ``raw mj_step``: ``mj_step(m, d, nstep=40)`` with ctrl set from a random action, no Python
  observation or reward; 1 thread, and 2 threads over a pool;
- ``raw rollout``: ``mujoco.rollout.Rollout(nthread=2)`` over the batch, one call per policy step
  (the ceiling of threaded physics);
- ``LocomotionEnv.step``: ``n_envs`` separate envs stepped in turn by a plain loop, 1 thread;
- ``VectorEnv reference``: the batch on 1 and 2 threads, each env's whole ``LocomotionEnv.step``
  in its thread (the per-env path);
- ``VectorEnv batch``: the batch path (:mod:`melacli.env.batch`) on 1 and 2 threads: per env
  only ctrl, ``mj_step`` and a copy of its fields, the rest numpy over the batch.

The batch path also times its own ``mj_step`` calls (thread CPU time), so its overhead is given
twice: against the ``raw mj_step`` row (other states: the raw robots never reset, and wall time)
and against the physics CPU time of exactly the states it stepped ("same states", steadier on
a shared machine).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import mujoco
import numpy as np

from melacli.env import robot
from melacli.env.control import reference_rate
from melacli.env.locomotion import LocomotionEnv
from melacli.env.vector import VectorEnv

_ACTION_POOL = 512  # pre-drawn random actions, reused cyclically (no RNG cost in the timing)


def _timed(step: Callable[[], int], seconds: float) -> tuple[float, float, float]:
    """Call ``step`` (returns the policy steps it did) for about ``seconds``; returns
    (steps per wall second, steps per CPU second of this process, CPU time / wall time)."""
    step()  # warm-up
    n = 0
    c0, t0 = time.process_time(), time.perf_counter()
    while True:
        n += step()
        wall = time.perf_counter() - t0
        if wall >= seconds:
            break
    cpu = time.process_time() - c0
    return n / wall, n / cpu, cpu / wall


class _Raw:
    """Raw physics of ``n`` robots started from env reset states, ctrl from random actions
    exactly as the env computes it, state restored to the start every ``episode`` steps."""

    def __init__(self, venv: VectorEnv, actions: np.ndarray) -> None:
        env = venv.envs[0]
        self.m = env.model
        self.nstep = env.n_substeps
        self.episode = env.max_steps
        self.datas = [e.physics.data for e in venv.envs]
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        self.spec = spec
        self.start = []
        for d in self.datas:
            s = np.empty(mujoco.mj_stateSize(self.m, spec))
            mujoco.mj_getState(self.m, d, s, spec)
            self.start.append(s)
        # joint references of the random actions (rad); ctrl is the env's rate toward them
        self.refs = robot.action_to_reference(actions.astype(np.float64))
        self.period = env.period
        self.limit = env.cfg.speed_limit
        self.acts = env._acts
        self.k = 0
        self.t = 0

    def _restore_if_due(self) -> None:
        self.t += 1
        if self.t % self.episode == 0:
            for d, s in zip(self.datas, self.start):
                mujoco.mj_setState(self.m, d, s, self.spec)

    def ctrl_for(self, i: int, act: np.ndarray) -> np.ndarray:
        """(nu,) the env's reference rate (rad/s) from ``act`` toward env ``i``'s action."""
        ref = self.refs[(self.k + i) % len(self.refs)]
        return reference_rate(ref, act, self.period, self.limit)

    def _set_ctrl(self, idx: range | np.ndarray) -> None:
        for i in idx:
            d = self.datas[i]
            d.ctrl[self.acts] = self.ctrl_for(i, d.act[self.acts])

    def step_serial(self) -> int:
        self._set_ctrl(range(len(self.datas)))
        for d in self.datas:
            mujoco.mj_step(self.m, d, nstep=self.nstep)
        self.k += 1
        self._restore_if_due()
        return len(self.datas)


def _raw_threaded(raw: _Raw, pool: ThreadPoolExecutor) -> Callable[[], int]:
    n = len(raw.datas)
    halves = np.array_split(np.arange(n), 2)

    def physics(idx: np.ndarray) -> None:
        for i in idx:
            mujoco.mj_step(raw.m, raw.datas[i], nstep=raw.nstep)

    def step() -> int:
        raw._set_ctrl(range(n))
        f = pool.submit(physics, halves[1])
        physics(halves[0])
        f.result()
        raw.k += 1
        raw._restore_if_due()
        return n

    return step


def _raw_rollout(raw: _Raw, nthread: int) -> tuple[Callable[[], int], Callable[[], None]]:
    """A batched policy step through ``mujoco.rollout``: full physics state in, 40 steps with a
    constant ctrl, last state out (becomes the next call's input)."""
    from mujoco import rollout

    m, n, nstep = raw.m, len(raw.datas), raw.nstep
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, full)
    state0 = np.empty((n, nstate))
    for i, d in enumerate(raw.datas):
        mujoco.mj_getState(m, d, state0[i], full)
    cur = state0.copy()
    scratch = [mujoco.MjData(m) for _ in range(nthread)]
    out = np.empty((n, nstep, nstate))
    sens = np.empty((n, nstep, m.nsensordata))
    control = np.zeros((n, nstep, m.nu))
    pool = rollout.Rollout(nthread=nthread)
    counter = {"t": 0}

    act0 = 1 + m.nq + m.nv  # FULLPHYSICS layout: time, qpos, qvel, act, ...
    act_idx = act0 + raw.acts

    def step() -> int:
        for i in range(n):
            control[i][:, raw.acts] = raw.ctrl_for(i, cur[i, act_idx])
        pool.rollout(m, scratch, cur, control, nstep=nstep, state=out, sensordata=sens)
        cur[:] = out[:, -1]
        raw.k += 1
        counter["t"] += 1
        if counter["t"] % raw.episode == 0:
            cur[:] = state0
        return n

    return step, pool.close


def bench_env(
    task: str = "trotting",
    n_envs: int = 8,
    repeats: int = 5,
    seconds: float = 1.0,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Measure policy steps/s of raw physics, LocomotionEnv and both VectorEnv paths in one run.

    Args:
        task: the task whose resets, rewards and terminations are used.
        n_envs: number of robots in every row (the same memory footprint everywhere).
        repeats: rounds over all configurations; medians are reported.
        seconds: wall time of each measurement.
        seed: seed of the envs and of the random actions.

    Returns:
        Rows with keys ``name``, ``threads``, ``n_envs``, ``steps_per_s`` (median policy
        steps per wall second, None on derived rows), ``steps_per_cpu_s`` (per CPU second of
        the process: steadier than wall time on a shared machine for 1-thread rows),
        ``ratio`` (measured rows: steps/s over raw mj_step on 1 thread; derived rows: the named
        ratio), ``spread`` (max/min - 1 over repeats), ``cpu``
        (median CPU/wall), ``target`` (a goal for derived rows, else "") and ``repeats``.
    """
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (_ACTION_POOL, 12)).astype(np.float32)

    # n_envs separate envs stepped in turn: the same memory footprint as the batched rows
    singles = [LocomotionEnv(task) for _ in range(n_envs)]
    for i, e in enumerate(singles):
        e.reset(seed=seed + i)
    single_k = {"k": 0}

    def env_step() -> int:
        k = single_k["k"]
        single_k["k"] += 1
        for i, env in enumerate(singles):
            _, _, te, tr, _ = env.step(actions[(k + i) % _ACTION_POOL])
            if te or tr:
                env.reset()
        return n_envs

    v1 = VectorEnv(task, n_envs, n_threads=1, seed=seed, path="reference")
    v2 = VectorEnv(task, n_envs, n_threads=2, seed=seed, path="reference")
    b1 = VectorEnv(task, n_envs, n_threads=1, seed=seed, path="batch")
    b2 = VectorEnv(task, n_envs, n_threads=2, seed=seed, path="batch")
    vraw = VectorEnv(task, n_envs, n_threads=1, seed=seed)
    for v in (v1, v2, b1, b2, vraw):
        v.reset()
    pool = ThreadPoolExecutor(1)
    raw1 = _Raw(vraw, actions)
    vraw2 = VectorEnv(task, n_envs, n_threads=1, seed=seed)
    vraw2.reset()
    raw2 = _Raw(vraw2, actions)
    vroll = VectorEnv(task, n_envs, n_threads=1, seed=seed)
    vroll.reset()
    rollout_step, rollout_close = _raw_rollout(_Raw(vroll, actions), 2)

    def vec_step(v: VectorEnv) -> Callable[[], int]:
        # each batch its own action sequence: the reference and batch rows, on the same seeds,
        # go through the same states (the paths agree to 1e-16)
        batch_k = {"k": 0}

        def step() -> int:
            k = batch_k["k"]
            batch_k["k"] += 1
            idx = (np.arange(n_envs) + k) % _ACTION_POOL
            v.step(actions[idx])
            return n_envs

        return step

    configs: list[tuple[str, int, int, Callable[[], int]]] = [
        ("raw mj_step", 1, n_envs, raw1.step_serial),
        ("raw mj_step", 2, n_envs, _raw_threaded(raw2, pool)),
        ("raw rollout", 2, n_envs, rollout_step),
        ("LocomotionEnv.step", 1, n_envs, env_step),
        ("VectorEnv reference", 1, n_envs, vec_step(v1)),
        ("VectorEnv reference", 2, n_envs, vec_step(v2)),
        ("VectorEnv batch", 1, n_envs, vec_step(b1)),
        ("VectorEnv batch", 2, n_envs, vec_step(b2)),
    ]
    sps: list[list[float]] = [[] for _ in configs]
    cps: list[list[float]] = [[] for _ in configs]
    cpu: list[list[float]] = [[] for _ in configs]
    # the batch path's share of its CPU time inside its own mj_step calls, per repeat (1 thread)
    own_physics: list[float] = []
    stepper = b1._batch
    assert stepper is not None
    try:
        for _ in range(repeats):
            for j, (name, threads, _, fn) in enumerate(configs):
                before = float(stepper.mj_step_s.sum())
                c0 = time.process_time()
                s, sc, c = _timed(fn, seconds)
                if (name, threads) == ("VectorEnv batch", 1):
                    # _timed's warm-up step is inside both times
                    spent = time.process_time() - c0
                    own_physics.append((float(stepper.mj_step_s.sum()) - before) / spent)
                sps[j].append(s)
                cps[j].append(sc)
                cpu[j].append(c)
    finally:
        rollout_close()
        pool.shutdown()
        for v in (v1, v2, b1, b2, vraw, vraw2, vroll):
            v.close()
        for e in singles:
            e.close()

    med = [statistics.median(x) for x in sps]
    med_cpu = [statistics.median(x) for x in cps]
    raw_1 = med[0]
    rows: list[dict[str, Any]] = []
    for j, (name, threads, n, _) in enumerate(configs):
        rows.append(
            {
                "name": name,
                "threads": threads,
                "n_envs": n,
                "steps_per_s": med[j],
                "steps_per_cpu_s": med_cpu[j],
                "ratio": med[j] / raw_1,
                "spread": max(sps[j]) / min(sps[j]) - 1.0,
                "cpu": statistics.median(cpu[j]),
                "target": "",
                "repeats": repeats,
            }
        )

    def derived(name: str, value: float, target: str) -> dict[str, Any]:
        return {
            "name": name,
            "threads": None,
            "n_envs": None,
            "steps_per_s": None,
            "steps_per_cpu_s": None,
            "ratio": value,
            "spread": None,
            "cpu": None,
            "target": target,
            "repeats": repeats,
        }

    by = {(r["name"], r["threads"]): r["steps_per_s"] for r in rows}
    by_cpu = {(r["name"], r["threads"]): r["steps_per_cpu_s"] for r in rows}
    env_1 = by[("LocomotionEnv.step", 1)]
    ref_1, ref_2 = by[("VectorEnv reference", 1)], by[("VectorEnv reference", 2)]
    bat_1, bat_2 = by[("VectorEnv batch", 1)], by[("VectorEnv batch", 2)]
    raw_scaling = by[("raw mj_step", 2)] / raw_1
    rows += [
        derived("env overhead over raw (raw/env - 1)", raw_1 / env_1 - 1.0, ""),
        derived(
            "env overhead over raw, CPU time",
            by_cpu[("raw mj_step", 1)] / by_cpu[("LocomotionEnv.step", 1)] - 1.0,
            "",
        ),
        derived("VectorEnv reference overhead over raw", raw_1 / ref_1 - 1.0, ""),
        derived("VectorEnv batch overhead over raw", raw_1 / bat_1 - 1.0, "<= 0.15"),
        derived(
            "VectorEnv batch overhead over its own mj_step (same states, CPU time)",
            1.0 / statistics.median(own_physics) - 1.0,
            "<= 0.15",
        ),
        derived(
            "VectorEnv reference overhead over the same mj_step (CPU time)",
            (1.0 / statistics.median(own_physics))
            * by_cpu[("VectorEnv batch", 1)]
            / by_cpu[("VectorEnv reference", 1)]
            - 1.0,
            "",
        ),
        derived("VectorEnv batch / reference (1 thread)", bat_1 / ref_1, ""),
        derived(
            "VectorEnv batch / reference (1 thread, CPU time)",
            by_cpu[("VectorEnv batch", 1)] / by_cpu[("VectorEnv reference", 1)],
            "",
        ),
        derived("raw mj_step 2 threads / 1 thread", raw_scaling, ""),
        derived("VectorEnv reference 2 threads / 1 thread", ref_2 / ref_1, ""),
        derived("VectorEnv batch 2 threads / 1 thread", bat_2 / bat_1, ""),
        derived(
            "VectorEnv batch 2/1 threads over raw 2/1 (share of the parallelism on offer)",
            (bat_2 / bat_1) / raw_scaling,
            ">= 0.90",
        ),
        derived("VectorEnv reference 2/1 threads over raw 2/1", (ref_2 / ref_1) / raw_scaling, ""),
        derived("raw rollout 2 threads / raw mj_step 1", by[("raw rollout", 2)] / raw_1, ""),
    ]
    return rows
