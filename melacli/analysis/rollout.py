"""The data every analysis reads: a scripted rollout (or an eval HDF5) and the policy's outputs.

The scripted scenario (:class:`Scenario`) is of the paper's kind (Fig. 4, fig. S12, S21): each
episode starts in a fall pose (cycling ``poses``), the robot has to stand up and walk to a goal
placed ahead, to the left or to the right of its initial heading (cycling ``goals``), and, with
``push_n`` > 0, is pushed sideways on the trunk at ``push_at_s`` for ``push_s`` (a stand-in for
the flying box of fig. S21). A trotting expert starts from the reference gait instead. Episodes
always last ``seconds``: the task's contact and tilt terminations are off in these rollouts.

:func:`policy_outputs` then evaluates, on the visited observations, the gate weights, every
expert's own action, the synthesised action, and the actions of the stage-1 (pre-trained)
experts named in the run's ``meta.json`` (``init.fall_recovery`` / ``init.trotting``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from melacli.analysis.skills import label_skills, stride_mean, yaw_rate_world
from melacli.env import layout
from melacli.errors import MelaError
from melacli.export import SourcePolicy, load_source, single_thread

Progress = Callable[[str, int, int], None]


@dataclass
class Scenario:
    """The scripted analysis rollout (all lengths in s, forces in N, goals in m)."""

    episodes: int = 6
    seconds: float = 12.0
    seed: int = 0
    poses: tuple[str, ...] = ("supine", "left-side", "right-side", "prone", "crouch", "stand")
    goals: tuple[tuple[float, float], ...] = ((4.0, 0.0), (2.0, 3.0), (2.0, -3.0))
    """Goal (x ahead, y left) in the robot's initial heading frame."""
    push_at_s: float = 7.0
    push_s: float = 0.12
    push_n: float = 600.0
    """Lateral force on the trunk (N); 0 disables the disturbance."""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Traces:
    """Per policy step of one or more episodes (T steps in all)."""

    obs: np.ndarray  # (T, 25) float32 observations the policy saw
    episode: np.ndarray  # (T,) int episode index
    time_s: np.ndarray  # (T,) time since the episode start (s)
    gravity: np.ndarray  # (T, 3) unit gravity in the body frame (true state, unmasked)
    lin_vel: np.ndarray  # (T, 3) base velocity in the heading frame (m/s)
    yaw_rate: np.ndarray  # (T,) world yaw rate (rad/s)
    height: np.ndarray  # (T,) trunk height (m), NaN if unknown
    joint_pos: np.ndarray  # (T, 12) measured joint positions (rad)
    reference: np.ndarray  # (T, 12) filtered joint reference sent to the PD (rad), NaN if unknown
    action: np.ndarray  # (T, 12) policy action in [-1, 1] (NaN if unknown)
    disturbance: np.ndarray  # (T,) bool, a push acts during this step
    policy_hz: float = 25.0
    source: str = "rollout"
    notes: list[str] = field(default_factory=list)
    gate: np.ndarray | None = None  # (T, N) recorded gate weights (from a traces file)

    def __len__(self) -> int:
        return len(self.obs)

    def skills(self) -> np.ndarray:
        """(T,) motor-skill labels (:mod:`melacli.analysis.skills`), the turning rules on the
        yaw rate averaged over one gait period within each episode (``stride_mean``)."""
        w = stride_mean(self.yaw_rate, self.episode, self.policy_hz)
        return label_skills(self.gravity, self.lin_vel, w, self.height)

    def global_time(self) -> np.ndarray:
        """(T,) time running on across episodes (s), for time-series plots."""
        dt = 1.0 / self.policy_hz
        return np.arange(len(self), dtype=np.float64) * dt


def _state_row(env: Any) -> tuple[np.ndarray, np.ndarray, float, float]:
    p = env.physics
    g = p.gravity_in_body()
    return g, p.lin_vel_heading(), p.yaw_rate_world(), p.base_height()


def rollout(
    source: SourcePolicy, scenario: Scenario | None = None, progress: Progress | None = None
) -> Traces:
    """Play the scripted scenario with the policy's deterministic action."""
    from melacli.env.locomotion import LocomotionEnv

    sc = scenario or Scenario()
    task = source.task
    over = {"episode_s": sc.seconds, "terminate_on_body_contact": False, "terminate_on_tilt": False}
    env = LocomotionEnv(task, source.env_config | over)
    trunk = env.physics.idx.trunk
    xfrc = env.physics.data.xfrc_applied
    push = (int(round(sc.push_at_s * env.cfg.policy_hz)), int(round(sc.push_s * env.cfg.policy_hz)))
    cols: dict[str, list[Any]] = {
        k: []
        for k in Traces.__dataclass_fields__
        if k not in ("policy_hz", "source", "notes", "gate")
    }
    total = sc.episodes * env.max_steps
    done_steps = 0
    with single_thread(), contextlib.closing(env):
        for ep in range(sc.episodes):
            pose = "gait" if task == "trotting" else sc.poses[ep % len(sc.poses)]
            gx, gy = sc.goals[ep % len(sc.goals)]
            obs, _ = env.reset(
                seed=sc.seed + ep, options={"pose": pose, "yaw": 0.0, "goal": (gx, gy)}
            )
            k = 0
            while True:
                pushing = sc.push_n > 0 and push[0] <= k < push[0] + max(push[1], 1)
                xfrc[trunk, :3] = (0.0, sc.push_n, 0.0) if pushing else 0.0
                g, v, w, h = _state_row(env)
                with torch.no_grad():
                    out = source.actor(torch.as_tensor(obs, dtype=torch.float32)[None])
                act = torch.tanh(out.mean)[0].numpy().astype(np.float64)
                for key, val in (
                    ("obs", obs),
                    ("episode", ep),
                    ("time_s", k / env.cfg.policy_hz),
                    ("gravity", g),
                    ("lin_vel", v),
                    ("yaw_rate", w),
                    ("height", h),
                    ("joint_pos", env.physics.joint_pos()),
                    ("action", act),
                    ("disturbance", pushing),
                ):
                    cols[key].append(val)
                obs, _, term, trunc, info = env.step(act)
                cols["reference"].append(info.get("reference", np.full(12, np.nan)))
                k += 1
                done_steps += 1
                if progress is not None and done_steps % 25 == 0:
                    progress("rollout", done_steps, total)
                if term or trunc or info.get("diverged"):
                    break
            xfrc[trunk, :] = 0.0
    if progress is not None:
        progress("rollout", total, total)
    arrs = {k: np.asarray(v) for k, v in cols.items()}
    arrs["obs"] = arrs["obs"].astype(np.float32)
    arrs["disturbance"] = arrs["disturbance"].astype(bool)
    return Traces(**arrs, policy_hz=float(env.cfg.policy_hz), source=f"rollout:{task}")


def _obs_from_eval(g: dict[str, np.ndarray], notes: list[str]) -> np.ndarray:
    """Rebuild observations (T, 25) from ``mela eval`` state traces (no ``obs`` dataset).

    The gait phase is not in those traces: it is set to phase 0 at the first step, so the
    experts' own actions on trotting states are approximate (the gate weights are read as
    recorded). Goal fields use the recorded goal."""
    from melacli.env.physics import quat_to_mat, yaw_of

    q = np.asarray(g["base_quat"], np.float64)
    n = len(q)
    F = layout.FIELDS
    obs = np.zeros((n, layout.OBS_DIM))
    obs[:, F["joint_pos"]] = g["joint_pos"]
    obs[:, F["ang_vel"]] = g["base_ang_vel"]
    v = np.asarray(g["base_lin_vel"], np.float64)
    for i in range(n):
        R = quat_to_mat(q[i])
        yaw = yaw_of(q[i])
        c, s = np.cos(yaw), np.sin(yaw)
        obs[i, F["gravity"]] = -R[2]
        obs[i, F["lin_vel"]] = (c * v[i, 0] + s * v[i, 1], -s * v[i, 0] + c * v[i, 1], v[i, 2])
        if "goal" in g and "base_pos" in g:
            dx, dy = np.asarray(g["goal"][i]) - np.asarray(g["base_pos"][i][:2])
            obs[i, F["goal"]] = (c * dx + s * dy, -s * dx + c * dy)
    t = np.asarray(g.get("time", np.arange(n) * 0.04), np.float64)
    ang = 2 * np.pi * (t - t[0]) / 0.6
    obs[:, F["phase"]] = np.stack([np.sin(ang), np.cos(ang)], axis=1)
    msg = "traces hold no obs: observations rebuilt from states, gait phase assumed 0 at start"
    if msg not in notes:
        notes.append(msg)
    return obs.astype(np.float32)


def read_traces(path: str | Path, policy_hz: float = 25.0) -> Traces:
    """Traces from an HDF5 file, one episode per group that holds either

    - ``obs`` (T, 25) (optional beside it: ``time``/``time_s``, ``height``/``base_height``,
      ``reference``, ``action``, ``joint_pos``, ``gate``, ``disturbance``), or
    - the ``mela eval`` layout (``melacli.eval.results``: ``/<scenario>/episode_NNNN`` with
      ``base_quat``, ``base_lin_vel``, ``base_ang_vel``, ``joint_pos``, ``height``, ``yaw_rate``,
      ``reference``, ``action``, ``gate``...); observations are then rebuilt from the states
      (see :func:`_obs_from_eval`) and an episode's ``disturbance_s`` attribute marks the push.

    A ``policy_hz`` root attribute overrides ``policy_hz``. Recorded ``gate`` weights are used
    as they are (``Traces.gate``)."""
    import h5py

    p = Path(path)
    if not p.exists():
        raise MelaError(f"--traces: {p}: not found")
    groups: list[tuple[dict[str, np.ndarray], dict[str, Any]]] = []
    notes: list[str] = []
    try:
        with h5py.File(p, "r") as f:
            policy_hz = float(f.attrs.get("policy_hz", policy_hz))

            def visit(name: str, obj: Any) -> None:
                if not isinstance(obj, h5py.Group):
                    return
                if ("obs" in obj and obj["obs"].ndim == 2) or (
                    "base_quat" in obj and "joint_pos" in obj
                ):
                    data = {k: obj[k][()] for k in obj if isinstance(obj[k], h5py.Dataset)}
                    groups.append((data, dict(obj.attrs)))

            visit("", f)
            f.visititems(visit)
    except OSError as e:
        raise MelaError(f"--traces: {p}: not a readable HDF5 file ({e})") from None
    if not groups:
        raise MelaError(
            f"--traces: {p}: no group with an 'obs' (T, {layout.OBS_DIM}) dataset or mela eval "
            "state traces"
        )
    F = layout.FIELDS
    cols: dict[str, list[np.ndarray]] = {}
    gates: list[np.ndarray] = []
    for ep, (g, attrs) in enumerate(groups):
        o = np.asarray(g["obs"], np.float32) if "obs" in g else _obs_from_eval(g, notes)
        n = len(o)
        nan12 = np.full((n, 12), np.nan)
        t = np.asarray(g.get("time_s", g.get("time", np.arange(n) / policy_hz)), np.float64)
        t = t - t[0] if n else t
        dist = np.asarray(g.get("disturbance", np.zeros(n)), bool).reshape(n)
        onset = float(attrs.get("disturbance_s", np.nan))
        if np.isfinite(onset) and not dist.any() and n:
            dist[int(np.argmin(np.abs(t - onset)))] = True
        row = {
            "obs": o,
            "episode": np.full(n, ep),
            "time_s": t,
            "gravity": o[:, F["gravity"]].astype(np.float64),
            "lin_vel": o[:, F["lin_vel"]].astype(np.float64),
            "yaw_rate": np.asarray(
                g.get("yaw_rate", yaw_rate_world(o[:, F["gravity"]], o[:, F["ang_vel"]]))
            ).reshape(n),
            "height": np.asarray(g.get("base_height", g.get("height", np.full(n, np.nan)))),
            "joint_pos": np.asarray(g.get("joint_pos", o[:, F["joint_pos"]]), np.float64),
            "reference": np.asarray(g.get("reference", nan12), np.float64),
            "action": np.asarray(g.get("action", nan12), np.float64),
            "disturbance": dist,
        }
        for k, v in row.items():
            cols.setdefault(k, []).append(v)
        if "gate" in g:
            gates.append(np.asarray(g["gate"], np.float64))
    arrs = {k: np.concatenate(v) for k, v in cols.items()}
    gate = np.concatenate(gates) if gates and len(gates) == len(groups) else None
    return Traces(**arrs, policy_hz=policy_hz, source=str(p), notes=notes, gate=gate)


@dataclass
class PolicyOutputs:
    """The policy's parts evaluated on the traces' observations."""

    gate: np.ndarray | None  # (T, N) gate weights, None for a single expert
    synthesised: np.ndarray  # (T, 12) the policy's action tanh(mean)
    experts: np.ndarray | None  # (N, T, 12) each co-trained expert's own action
    pretrained: dict[str, np.ndarray]  # stage-1 expert name -> (T, 12) action
    notes: list[str] = field(default_factory=list)


def pretrained_experts(source: SourcePolicy) -> tuple[dict[str, torch.nn.Module], list[str]]:
    """The stage-1 experts a co-trained run started from (``meta.init``), where still present."""
    from melacli.checkpoint import load_policy, resolve_policy_file
    from melacli.policies import file_sha256

    init = source.blob.get("meta", {}).get("init") or {}
    experts, notes = {}, []
    for name in ("fall_recovery", "trotting"):
        path = init.get(name)
        if not path:
            continue
        try:
            file = resolve_policy_file(path)
            want = init.get(f"{name}_sha256")
            if want and file_sha256(file) != want:
                raise MelaError(f"{path} is not the file this run started from (sha256 differs)")
            experts[name] = load_policy(file, expect_arch="expert")[0].eval()
        except MelaError as e:
            notes.append(f"pre-trained {name} expert skipped: {e}")
    return experts, notes


def traced_outputs(source: SourcePolicy, traces: Traces) -> PolicyOutputs:
    """:func:`policy_outputs` on the traces, with the recorded gate weights where there are."""
    out = policy_outputs(source, traces.obs)
    if traces.gate is not None and out.gate is not None:
        if traces.gate.shape == out.gate.shape:
            out.gate = traces.gate
        else:
            out.notes.append(f"recorded gate {traces.gate.shape} ignored, recomputed instead")
    return out


@torch.no_grad()
def policy_outputs(source: SourcePolicy, obs: np.ndarray, batch: int = 4096) -> PolicyOutputs:
    """Gate, synthesised, per-expert and pre-trained actions on ``obs`` (T, 25), batched."""
    actor = source.actor
    pre, notes = pretrained_experts(source) if source.gated else ({}, [])
    parts: dict[str, list[np.ndarray]] = {"syn": [], "gate": [], "experts": []}
    pre_parts: dict[str, list[np.ndarray]] = {k: [] for k in pre}
    for s in range(0, len(obs), batch):
        x = torch.as_tensor(np.asarray(obs[s : s + batch], np.float32))
        out = actor(x)
        parts["syn"].append(torch.tanh(out.mean).numpy())
        if out.gate is not None:
            parts["gate"].append(out.gate.numpy())
            allout = actor.experts.all_outputs(actor.expert_in(x))  # (N, B, 2A)
            parts["experts"].append(torch.tanh(allout[..., : actor.act_dim]).numpy())
        for k, m in pre.items():
            pre_parts[k].append(torch.tanh(m(x).mean).numpy())
    a = actor.act_dim
    n = int(actor.spec.get("n_experts", 1))
    return PolicyOutputs(
        gate=np.concatenate(parts["gate"]) if source.gated else None,
        synthesised=np.concatenate(parts["syn"]) if len(obs) else np.zeros((0, a)),
        experts=(np.concatenate(parts["experts"], axis=1) if len(obs) else np.zeros((n, 0, a)))
        if source.gated
        else None,
        pretrained={k: np.concatenate(v) for k, v in pre_parts.items()},
        notes=notes,
    )


def require_gated(source: SourcePolicy, what: str) -> None:
    if not source.gated:
        raise MelaError(
            f"{what}: needs a gated policy (mela or moe); {source.policy_file} holds an "
            f"'{source.arch}' policy"
        )


def collect(
    run_or_policy: str | Path | SourcePolicy,
    scenario: Scenario | None = None,
    traces_file: str | Path | None = None,
    progress: Progress | None = None,
) -> tuple[SourcePolicy, Traces]:
    """Load the policy and its traces: from ``traces_file`` if given, else a scripted rollout."""
    src = load_source(run_or_policy)
    if traces_file is not None:
        return src, read_traces(traces_file)
    return src, rollout(src, scenario, progress)


def default_out_dir(source: SourcePolicy) -> Path:
    """``<run>/analysis`` beside the policy file; ``analysis/<name>`` in the working folder
    for a shipped policy (never inside the installed package)."""
    from melacli.policies import is_shipped_file

    if is_shipped_file(source.policy_file):
        return Path("analysis") / source.policy_file.stem
    return source.policy_file.parent / "analysis"


def analysis_config(
    name: str,
    source: SourcePolicy,
    traces: Traces,
    scenario: Scenario | None,
    traces_file: str | Path | None,
    notes: list[str] | None = None,
) -> dict[str, Any]:
    """The ``config`` attribute of an analysis file: options, scenario, source, label rules."""
    from melacli.analysis import skills

    rules = {
        k: getattr(skills, k)
        for k in dir(skills)
        if k.isupper() and k.endswith(("_GZ", "_GY", "_DEG", "_M", "_S"))
    }
    return {
        "analysis": name,
        "source": {
            "policy_file": str(source.policy_file.resolve()),
            "run": str(source.policy_file.parent.resolve()),
            "arch": source.arch,
            "task": source.task,
            "actor": source.actor.spec,
        },
        "traces": {
            "from": traces.source,
            "file": None if traces_file is None else str(Path(traces_file).resolve()),
            "steps": len(traces),
            "episodes": int(len(np.unique(traces.episode))),
            "policy_hz": traces.policy_hz,
        },
        "scenario": None if traces_file is not None else (scenario or Scenario()).to_dict(),
        "skill_rules": rules,
        "notes": [*traces.notes, *(notes or [])],
    }
