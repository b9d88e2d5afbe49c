"""``mela eval``: run a policy through the scenarios, measure, and write the summary and traces.

Episodes are seeded: episode ``i`` of a scenario draws its terrain from
``SeedSequence([seed, i])`` (first word) and resets the env with the second, so results do not
depend on ``--workers`` (each episode is computed alone, in any process). With ``workers > 1``
the episodes run in a ``ProcessPoolExecutor`` (spawned processes, torch at one thread).

Policies (:func:`load_any_policy`): a run folder or ``policy.pt`` (``melacli.checkpoint``), the
string ``baseline`` (``melacli.eval.baseline``), or an exported ``.onnx`` / ``.npz`` file through
``melacli.export.load_exported`` (see :class:`ExportedPolicy` for the contract). The env gives
the full 25-entry observation; each policy zeroes the fields its training task did not observe.

Output folder (``--out``, default ``evals/<scenario>-<time>``)::

    summary.json   per scenario: params, success rule, success rate with its 95 % Wilson
                   interval, every metric's mean/std/min/max/n, and each episode's figures
    traces.h5      per-episode traces (layout below)
    <scenario>.mp4 with --video: the first episode, gate weights beside it for gated policies

Both files are written to a temporary file in the same folder, then moved with os.replace.

traces.h5 layout (schema version 1)::

    /                        attrs: format="mela-eval-traces", schema_version=1, mela_version,
                             created, policy (JSON), seed, episodes, config (JSON: every
                             scenario's params), fields (JSON: name -> [shape, meaning])
    /<scenario>/             attrs: task, description, params (JSON), success_rule
    /<scenario>/episode_0000 attrs: episode, seed, init_pose, start_upright, success, diverged,
                             disturbance_s (NaN if none), metrics (JSON)
        time, base_pos, base_quat, base_lin_vel, base_ang_vel, rpy, tilt, ground, height,
        forward_speed, yaw_rate, joint_pos, joint_vel, action, reference, torque,
        foot_contact, body_contact, trunk_contact, reward, goal   (T rows, one per 40 ms step;
        each dataset's attrs: shape, meaning with units; see melacli.eval.metrics.TRACE_FIELDS)
        gate                 (T, N) expert weights, MELA and MoE policies only
        reward_terms/<term>  (T,) each table S3 term of the task's reward
"""

from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import mujoco
import numpy as np

from melacli import __version__
from melacli.env import layout
from melacli.errors import MelaError
from melacli.eval import metrics as em
from melacli.eval.scenarios import SCENARIOS, TRUNK_GEOM, Scenario, ScenarioParams, select

SCHEMA_VERSION = 1
TRACES_FORMAT = "mela-eval-traces"
SUMMARY_FORMAT = "mela-eval-summary"


# ------------------------------------------------------------------------------------ policies
class PolicyFn(Protocol):
    """What the runner drives: ``reset(env)`` at each episode start, then ``act`` each step."""

    name: str
    n_experts: int  # 0 for policies without a gate

    def reset(self, env: Any) -> None: ...

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """obs (25,) float32, the full observation -> action (12,) in [-1, 1], gate (N,)|None."""
        ...


class TorchPolicy:
    """A trained actor (run folder or policy.pt): deterministic action ``tanh(mean)``."""

    def __init__(self, path: str | Path) -> None:
        import torch

        from melacli.checkpoint import load_policy
        from melacli.env.tasks import TASKS

        self._torch = torch
        self.actor, blob = load_policy(path)
        meta = blob.get("meta", {}) or {}
        self.task = str(meta.get("task", "target-following"))
        fields = TASKS[self.task].obs_fields if self.task in TASKS else tuple(layout.FIELDS)
        self.mask = layout.mask_for(fields)
        self.arch = str(blob["actor_spec"]["arch"])
        self.n_experts = int(getattr(self.actor, "n_experts", 1)) if self.arch != "expert" else 0
        self.name = str(path)

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        torch = self._torch
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, np.float32) * self.mask).unsqueeze(0)
            mean, _, gate = self.actor(x)
            a = torch.tanh(mean)[0].double().numpy()
        return a, (gate[0].double().numpy() if gate is not None else None)

    def describe(self) -> dict[str, Any]:
        return {"kind": "torch", "arch": self.arch, "task": self.task, "n_experts": self.n_experts}


class ExportedPolicy:
    """An exported policy. Contract of the hook ``melacli.export.load_exported(path)``: it
    returns ``(fn, meta)`` with ``fn(obs (B, 25) float32) -> (action (B, 12) in [-1, 1],
    gate (B, N) or None)`` and ``meta`` a dict with at least ``task``."""

    def __init__(self, path: Path) -> None:
        try:
            from melacli import export  # type: ignore[attr-defined]
        except ImportError:
            export = None
        if export is None or not hasattr(export, "load_exported"):
            raise MelaError(
                f"--policy: {path}: exported policies need melacli.export (load_exported); "
                "give a run folder, a policy.pt or baseline instead"
            )
        from melacli.env.tasks import TASKS

        self.fn, meta = export.load_exported(path)
        self.task = str((meta or {}).get("task", "target-following"))
        fields = TASKS[self.task].obs_fields if self.task in TASKS else tuple(layout.FIELDS)
        self.mask = layout.mask_for(fields)
        n = int((meta or {}).get("n_experts", 0) or 0)
        self.n_experts = n if n > 1 else 0
        self.name = str(path)

    def reset(self, env: Any) -> None:
        pass

    def act(self, obs: np.ndarray, env: Any) -> tuple[np.ndarray, np.ndarray | None]:
        a, g = self.fn((np.asarray(obs, np.float32) * self.mask)[None])
        return np.asarray(a, np.float64)[0], (None if g is None else np.asarray(g)[0])

    def describe(self) -> dict[str, Any]:
        return {"kind": "exported", "task": self.task, "n_experts": self.n_experts}


POLICY_HELP = "a run folder, a policy.pt, an exported .onnx/.npz/.jit.pt file, or baseline"


def load_any_policy(spec: str | Path) -> PolicyFn:
    """``baseline`` | run folder | ``.pt`` file | ``.onnx``/``.npz`` export -> a policy."""
    if str(spec) == "baseline":
        from melacli.eval.baseline import BaselineController

        return BaselineController()
    p = Path(spec)
    if not p.exists():
        raise MelaError(f"--policy: '{spec}' not found; give {POLICY_HELP}")
    if p.name.endswith(".jit.pt") or p.suffix in (".onnx", ".npz"):  # melacli.export files
        return ExportedPolicy(p)
    if p.is_dir() or p.suffix == ".pt":
        return TorchPolicy(p)
    raise MelaError(f"--policy: '{spec}' has an unknown type '{p.suffix}'; give {POLICY_HELP}")


def describe_policy(pol: PolicyFn) -> dict[str, Any]:
    if hasattr(pol, "describe"):
        return {"spec": pol.name, **pol.describe()}
    return {"spec": pol.name, "kind": "baseline", "n_experts": 0}


# ------------------------------------------------------------------------------------ episodes
@dataclass
class EpisodeResult:
    """One episode: its trace, metrics and verdict."""

    scenario: str
    episode: int
    seed: int
    success: bool
    diverged: bool
    metrics: dict[str, Any]
    trace: em.Trace
    frames: list[np.ndarray] = field(default_factory=list)


def episode_seeds(seed: int, episode: int) -> tuple[int, int]:
    """(terrain seed, env reset seed) of an episode."""
    a, b = np.random.SeedSequence([int(seed), int(episode)]).generate_state(2)
    return int(a), int(b)


class _Recorder:
    """Collects the per-step rows of a trace."""

    def __init__(self, env: Any) -> None:
        m = env.model
        self.rows: dict[str, list[Any]] = {k: [] for k in em.TRACE_FIELDS}
        self.terms: dict[str, list[float]] = {}
        self.trunk = env.physics.idx.trunk
        self.trunk_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, TRUNK_GEOM)
        self.robot_geoms = env.physics.idx.robot_geom_mask
        self._down = np.array([0.0, 0.0, -1.0])
        self._gid = np.zeros(1, dtype=np.int32)

    def ground_under(self, env: Any, pos: np.ndarray) -> float:
        """Height (m) of the first non-trunk surface below the trunk centre (0 if none)."""
        dist = mujoco.mj_ray(
            env.model, env.physics.data, pos, self._down, None, 1, self.trunk, self._gid
        )
        return float(pos[2] - dist) if dist >= 0 else 0.0

    def trunk_touches_world(self, env: Any) -> bool:
        d = env.physics.data
        for g1, g2 in d.contact.geom[: d.ncon].tolist():
            if g1 == self.trunk_geom and not self.robot_geoms[g2]:
                return True
            if g2 == self.trunk_geom and not self.robot_geoms[g1]:
                return True
        return False

    def add(self, env: Any, action: np.ndarray, info: dict, reward: float, gate: Any) -> None:
        p = env.physics
        pos = p.base_pos()
        ground = self.ground_under(env, pos)
        roll, pitch = p.roll_pitch()
        r = self.rows
        r["time"].append(env.t)
        r["base_pos"].append(pos)
        r["base_quat"].append(p.base_quat())
        r["base_lin_vel"].append(p.base_lin_vel_world())
        r["base_ang_vel"].append(p.base_ang_vel_body())
        r["rpy"].append((roll, pitch, p.yaw()))
        r["tilt"].append(p.tilt())
        r["ground"].append(ground)
        r["height"].append(pos[2] - ground)
        r["forward_speed"].append(p.lin_vel_heading()[0])
        r["yaw_rate"].append(p.yaw_rate_world())
        r["joint_pos"].append(p.joint_pos())
        r["joint_vel"].append(p.joint_vel())
        r["action"].append(np.asarray(action, np.float64))
        r["reference"].append(np.asarray(info.get("reference", np.full(12, np.nan))))
        r["torque"].append(p.joint_torque())
        r["foot_contact"].append(np.asarray(info.get("foot_contacts", np.zeros(4, bool))))
        r["body_contact"].append(bool(info.get("body_contact", False)))
        r["trunk_contact"].append(self.trunk_touches_world(env))
        r["reward"].append(float(reward))
        r["goal"].append(np.asarray(env.goal, np.float64).copy())
        if gate is not None:
            r["gate"].append(np.asarray(gate, np.float64))
        for k, v in info.get("reward_terms", {}).items():
            self.terms.setdefault(k, []).append(float(v))

    def arrays(self) -> dict[str, np.ndarray]:
        shapes = {"base_pos": 3, "base_quat": 4, "base_lin_vel": 3, "base_ang_vel": 3, "rpy": 3}
        shapes |= {"joint_pos": 12, "joint_vel": 12, "action": 12, "reference": 12}
        shapes |= {"torque": 12, "foot_contact": 4, "goal": 2}
        out: dict[str, np.ndarray] = {}
        for k, v in self.rows.items():
            if k == "gate" and not v:
                continue
            dtype = bool if k in ("foot_contact", "body_contact", "trunk_contact") else np.float64
            a = np.asarray(v, dtype=dtype)
            if not v and k in shapes:
                a = a.reshape(0, shapes[k])
            out[k] = a
        return out


def run_episode(
    scenario: Scenario,
    params: ScenarioParams,
    policy: PolicyFn,
    seed: int,
    episode: int,
    render: bool = False,
    width: int = 320,
    height: int = 240,
) -> EpisodeResult:
    """Play episode ``episode`` of ``scenario`` with ``policy``; deterministic in ``seed``."""
    from melacli.env.locomotion import LocomotionEnv

    model_seed, env_seed = episode_seeds(seed, episode)
    model = scenario.build_model(params, np.random.default_rng(model_seed))
    env = LocomotionEnv(
        scenario.task,
        scenario.env_config(params),
        render_mode="rgb_array" if render else None,
        model=model,
        width=width,
        height=height,
    )
    try:
        env.mask = np.ones_like(env.mask)  # full observation; each policy masks its own
        obs, _ = env.reset(seed=env_seed, options=scenario.reset_options(params, episode))
        state: dict[str, Any] = {}
        scenario.begin(env, params, state)
        start_upright = bool(
            em.is_upright(env.physics.tilt(), _height_above_ground(env), env.cfg.target_height)
        )
        policy.reset(env)
        rec = _Recorder(env)
        frames = [env.render()] if render else []
        diverged = False
        while True:
            scenario.hook(env, env.t, params, state)
            action, gate = policy.act(obs, env)
            obs, reward, term, trunc, info = env.step(action)
            if info.get("diverged"):
                diverged = True
                break
            rec.add(env, action, info, reward, gate)
            if render:
                frames.append(env.render())
            if term or trunc:
                break
        tr = em.Trace(
            data=rec.arrays(),
            dt=env.period,
            target_height=env.cfg.target_height,
            reference_speed=env.cfg.gait.forward_speed,
            gait_period=env.cfg.gait.period_s,
            torque_limit=env.model.actuator_forcerange[env.physics.idx.actuators, 1].copy(),
            reward_terms={k: np.asarray(v) for k, v in rec.terms.items()},
            info={
                "init_pose": env.init_pose,
                "start_upright": start_upright,
                "seed": env_seed,
                "diverged": diverged,
            },
        )
    finally:
        env.close()
    t_d = scenario.disturbance_time(tr, params)
    metrics = em.episode_metrics(tr, t_d, scenario.tracks_target, scenario.task != "fall-recovery")
    metrics |= scenario.extra_metrics(tr, params)
    ok = (not diverged) and len(tr) > 0 and scenario.success(tr, params)
    metrics["diverged"] = diverged
    return EpisodeResult(scenario.name, episode, env_seed, bool(ok), diverged, metrics, tr, frames)


def _height_above_ground(env: Any) -> float:
    pos = env.physics.base_pos()
    return pos[2] - _Recorder(env).ground_under(env, pos)


# --------------------------------------------------------------------------------- the workers
_POLICY_CACHE: dict[str, PolicyFn] = {}


def _init_worker() -> None:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass


def _job(args: tuple[str, dict[str, Any], str, int, int]) -> EpisodeResult:
    """Worker entry: one episode, by names and plain data (picklable)."""
    name, params, spec, seed, episode = args
    scen = SCENARIOS[name]
    p = scen.Params.model_validate(params)
    if spec not in _POLICY_CACHE:
        _POLICY_CACHE[spec] = load_any_policy(spec)
    return run_episode(scen, p, _POLICY_CACHE[spec], seed, episode)


# ------------------------------------------------------------------------------------ summary
def _stats(values: list[Any]) -> dict[str, float | int | None]:
    x = np.array(
        [float(v) for v in values if v is not None and not isinstance(v, bool)], dtype=np.float64
    )
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "std": None, "min": None, "max": None, "n": 0}
    return {
        "mean": float(x.mean()),
        "std": float(x.std()),
        "min": float(x.min()),
        "max": float(x.max()),
        "n": int(x.size),
    }


def _clean(v: Any) -> Any:
    """JSON-safe: NaN/inf -> None, numpy scalars -> Python."""
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def summarise(scenario: Scenario, params: ScenarioParams, results: list[EpisodeResult]) -> dict:
    """One scenario's entry of summary.json."""
    n = len(results)
    k = sum(r.success for r in results)
    lo, hi = em.wilson_interval(k, n)
    keys: list[str] = []
    for r in results:
        keys += [x for x in r.metrics if x not in keys]
    metrics = {key: _stats([r.metrics.get(key) for r in results]) for key in keys}
    metrics["falls"]["total"] = int(sum(int(r.metrics.get("falls") or 0) for r in results))
    return _clean(
        {
            "description": scenario.description,
            "task": scenario.task,
            "params": params.model_dump(),
            "success_rule": scenario.success_rule,
            "episodes": n,
            "successes": k,
            "success_rate": k / n if n else None,
            "success_ci95": [lo, hi],
            "diverged": int(sum(r.diverged for r in results)),
            "metrics": metrics,
            "per_episode": [
                {
                    "episode": r.episode,
                    "seed": r.seed,
                    "init_pose": r.trace.info.get("init_pose"),
                    "success": r.success,
                    **r.metrics,
                }
                for r in results
            ],
        }
    )


# -------------------------------------------------------------------------------------- files
def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp{os.getpid()}")


def write_summary(path: Path, summary: dict[str, Any]) -> Path:
    """Write summary.json atomically."""
    from melacli.checkpoint import atomic_write_json

    atomic_write_json(path, summary)
    return path


def write_traces(path: Path, header: dict[str, Any], groups: list[tuple[Scenario, Any, list]]):
    """Write traces.h5 (layout in the module docstring) to a temp file, then os.replace."""
    import h5py

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = TRACES_FORMAT
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["mela_version"] = __version__
            f.attrs["created"] = header["created"]
            f.attrs["policy"] = json.dumps(header["policy"])
            f.attrs["seed"] = int(header["seed"])
            f.attrs["episodes"] = int(header["episodes"])
            f.attrs["config"] = json.dumps(_clean(header["config"]))
            f.attrs["fields"] = json.dumps({k: list(v) for k, v in em.TRACE_FIELDS.items()})
            for scen, params, results in groups:
                g = f.create_group(scen.name)
                g.attrs["task"] = scen.task
                g.attrs["description"] = scen.description
                g.attrs["params"] = json.dumps(_clean(params.model_dump()))
                g.attrs["success_rule"] = scen.success_rule
                for r in results:
                    e = g.create_group(f"episode_{r.episode:04d}")
                    e.attrs["episode"] = r.episode
                    e.attrs["seed"] = r.seed
                    e.attrs["init_pose"] = str(r.trace.info.get("init_pose", ""))
                    e.attrs["start_upright"] = bool(r.trace.info.get("start_upright", True))
                    e.attrs["success"] = r.success
                    e.attrs["diverged"] = r.diverged
                    t_d = r.metrics.get("disturbance_s")
                    e.attrs["disturbance_s"] = float("nan") if t_d is None else float(t_d)
                    e.attrs["metrics"] = json.dumps(_clean(r.metrics))
                    for k, a in r.trace.data.items():
                        ds = e.create_dataset(k, data=a, compression="gzip", compression_opts=4)
                        shape, meaning = em.TRACE_FIELDS[k]
                        ds.attrs["shape"] = shape
                        ds.attrs["meaning"] = meaning
                    rt = e.create_group("reward_terms")
                    for k, a in r.trace.reward_terms.items():
                        rt.create_dataset(k, data=a)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


# ------------------------------------------------------------------------------------- runner
@dataclass
class EvalResult:
    out_dir: Path
    summary: dict[str, Any]
    summary_path: Path
    traces_path: Path
    videos: list[Path]


def default_out_dir(scenario: str, root: Path = Path("evals")) -> Path:
    """``evals/<scenario>-YYYYmmdd-HHMMSS`` (suffixed if taken)."""
    base = Path(root) / f"{scenario}-{time.strftime('%Y%m%d-%H%M%S')}"
    p, k = base, 1
    while p.exists():
        p = Path(f"{base}-{k}")
        k += 1
    return p


def evaluate(
    scenario: str,
    policy: str,
    episodes: int = 10,
    workers: int = 1,
    seed: int = 0,
    overrides: Sequence[str] = (),
    out_dir: Path | None = None,
    video: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``scenario`` (a name or ``all``) with ``policy``."""
    if episodes < 1:
        raise MelaError(f"--episodes: {episodes} must be at least 1")
    if workers < 1:
        raise MelaError(f"--workers: {workers} must be at least 1")
    chosen = select(scenario, overrides)
    pol = load_any_policy(policy)  # errors early, in this process
    jobs = [
        (s.name, p.model_dump(), str(policy), int(seed), i)
        for s, p in chosen
        for i in range(episodes)
    ]
    results: list[EpisodeResult] = []
    total = len(jobs)
    if workers == 1:
        _POLICY_CACHE[str(policy)] = pol
        for j in jobs:
            results.append(_job(j))
            if progress:
                progress(len(results), total)
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as ex:
            futures = [ex.submit(_job, j) for j in jobs]
            for fut in futures:
                results.append(fut.result())
                if progress:
                    progress(len(results), total)
    out = Path(out_dir) if out_dir is not None else default_out_dir(scenario)
    out.mkdir(parents=True, exist_ok=True)
    created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    groups = []
    for s, p in chosen:
        groups.append((s, p, [r for r in results if r.scenario == s.name]))
    pdesc = describe_policy(pol)
    header = {
        "created": created,
        "policy": pdesc,
        "seed": seed,
        "episodes": episodes,
        "config": {s.name: p.model_dump() for s, p in chosen},
    }
    summary = {
        "format": SUMMARY_FORMAT,
        "schema_version": SCHEMA_VERSION,
        "mela_version": __version__,
        "created": created,
        "policy": pdesc,
        "scenario": scenario,
        "seed": seed,
        "episodes": episodes,
        "scenarios": {s.name: summarise(s, p, rs) for s, p, rs in groups},
        "files": {"traces": "traces.h5"},
    }
    videos: list[Path] = []
    if video:
        from melacli.eval.video import render_video

        for s, p in chosen:
            videos.append(render_video(out / f"{s.name}.mp4", s, p, pol, seed))
        summary["files"]["videos"] = [v.name for v in videos]
    traces_path = write_traces(out / "traces.h5", header, groups)
    summary_path = write_summary(out / "summary.json", summary)
    return EvalResult(out, summary, summary_path, traces_path, videos)
