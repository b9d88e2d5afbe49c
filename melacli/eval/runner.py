"""``mela eval``: run a policy through the scenarios, measure, and write the summary and traces.

Episodes are seeded: episode ``i`` of a scenario draws its terrain from
``SeedSequence([seed, i])`` (first word) and resets the env with the second, so results do not
depend on ``--workers`` (each episode is computed alone, in any process). With ``workers > 1``
the episodes run in a ``ProcessPoolExecutor`` (spawned processes, torch at one thread).

Policies (:func:`~melacli.eval.policies.load_any_policy`): a run folder or ``policy.pt``
(``melacli.checkpoint``), the string ``baseline`` (``melacli.eval.baseline``), or an exported
``.onnx`` / ``.npz`` file through ``melacli.export.load_exported`` (see
:class:`~melacli.eval.policies.ExportedPolicy` for the contract). The env gives the full
25-entry observation; each policy zeroes the fields its training task did not observe.

Output folder (``--out``, default ``evals/<scenario>-<time>``)::

    summary.json   per scenario: params, success rule, success rate with its 95 % Wilson
                   interval, every metric's mean/std/min/max/n, and each episode's figures
    traces.h5      per-episode traces (layout below)
    <scenario>.mp4 with --video: the first episode, gate weights beside it for gated policies
    <scenario>_footfall.png  trotting scenarios: the first episode's footfall diagram (fig. S2B)

Both files are written to a temporary file in the same folder, then moved with os.replace.
The folder is made and checked before the first episode; each finished episode is written at
once to ``partial/<scenario>_episode_NNNN.h5`` (removed once ``traces.h5`` holds them all), so
a killed worker or a failed final write loses no finished episode.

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

import multiprocessing as mp
import shutil
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from melacli import __version__
from melacli.checkpoint import prepare_output_dir
from melacli.errors import MelaError
from melacli.eval.policies import PolicyFn, describe_policy, load_any_policy
from melacli.eval.results import (
    SCHEMA_VERSION,
    SUMMARY_FORMAT,
    summarise,
    write_summary,
    write_traces,
)
from melacli.eval.rollout import EpisodeResult, run_episode
from melacli.eval.scenarios import SCENARIOS, select
from melacli.eval.scenarios.base import Scenario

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


# ------------------------------------------------------------------------------------- runner
@dataclass
class EvalResult:
    out_dir: Path
    summary: dict[str, Any]
    summary_path: Path
    traces_path: Path
    videos: list[Path]


def write_footfalls(out: Path, groups: list[tuple[Scenario, Any, list]]) -> list[Path]:
    """``<scenario>_footfall.png`` for each trotting scenario: the feet of its first episode
    against time (fig. S2B), its gait figures in the title."""
    from melacli.eval.gait import plot_footfall

    paths = []
    for s, _, results in groups:
        if s.task != "trotting" or not results:
            continue
        r = min(results, key=lambda x: x.episode)
        m = r.metrics
        info = {
            "diag": f"{m.get('diagonal_corr', float('nan')):.2f}",
            "anti": f"{m.get('anti_corr', float('nan')):.2f}",
            "cadence": f"{m.get('cadence_s', float('nan')):.2f}s",
            "touchdowns/stride front": f"{m.get('touchdowns_front', float('nan')):.1f}",
            "hind": f"{m.get('touchdowns_hind', float('nan')):.1f}",
        }
        tr = r.trace
        paths.append(
            plot_footfall(
                out / f"{s.name}_footfall.png",
                tr["foot_contact"],
                tr["time"],
                title=f"{s.name} episode {r.episode}",
                info=info,
            )
        )
    return paths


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
    backend: str = "local",
    address: str | None = None,
) -> EvalResult:
    """Run ``episodes`` seeded episodes of ``scenario`` (a name or ``all``) with ``policy``;
    ``backend`` ``ray``: as Ray tasks (:mod:`melacli.eval.raypool`; local Ray of ``workers``
    CPUs, or the cluster at ``address``), with the same results."""
    if backend not in ("local", "ray"):
        raise MelaError(f"--backend: '{backend}' unknown; choose local or ray")
    if backend == "ray":
        from melacli.raycluster import require_ray

        require_ray()
    if episodes < 1:
        raise MelaError(f"--episodes: {episodes} must be at least 1")
    if workers < 1:
        raise MelaError(f"--workers: {workers} must be at least 1")
    chosen = select(scenario, overrides)
    pol = load_any_policy(policy)  # errors early, in this process
    out = Path(out_dir) if out_dir is not None else default_out_dir(scenario)
    prepare_output_dir(out, "--out")  # before the episodes: a bad folder loses nothing
    partial = out / "partial"
    pdesc = describe_policy(pol)
    params_of = {s.name: (s, p) for s, p in chosen}

    def keep(r: EpisodeResult) -> None:
        """Each finished episode is written at once (kept if a worker is killed later)."""
        s, p = params_of[r.scenario]
        head = {"created": "", "policy": pdesc, "seed": seed, "episodes": 1, "config": {}}
        write_traces(partial / f"{r.scenario}_episode_{r.episode:04d}.h5", head, [(s, p, [r])])

    jobs = [
        (s.name, p.model_dump(), str(policy), int(seed), i)
        for s, p in chosen
        for i in range(episodes)
    ]
    results: list[EpisodeResult] = []
    total = len(jobs)
    if backend == "ray":
        from melacli.eval.raypool import run_episodes

        def arrived(r: EpisodeResult) -> None:
            results.append(r)
            keep(r)
            if progress:
                progress(len(results), total)

        run_episodes(jobs, arrived, address, workers)
        results.sort(key=lambda r: (r.scenario, r.episode))
    elif workers == 1:
        _POLICY_CACHE[str(policy)] = pol
        for j in jobs:
            results.append(_job(j))
            keep(results[-1])
            if progress:
                progress(len(results), total)
    else:
        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as ex:
            futures = [ex.submit(_job, j) for j in jobs]
            try:
                for fut in as_completed(futures):
                    results.append(fut.result())
                    keep(results[-1])
                    if progress:
                        progress(len(results), total)
            except BrokenProcessPool:
                raise MelaError(
                    f"--workers: an eval worker died (killed or out of memory) after "
                    f"{len(results)} of {total} episodes; the finished ones are in {partial}",
                    exit_code=1,
                ) from None
        results.sort(key=lambda r: (r.scenario, r.episode))
    created = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    groups = []
    for s, p in chosen:
        groups.append((s, p, [r for r in results if r.scenario == s.name]))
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
    footfalls = write_footfalls(out, groups)
    if footfalls:
        summary["files"]["footfall"] = [f.name for f in footfalls]
    traces_path = write_traces(out / "traces.h5", header, groups)
    summary_path = write_summary(out / "summary.json", summary)
    shutil.rmtree(partial, ignore_errors=True)  # all in traces.h5 now
    return EvalResult(out, summary, summary_path, traces_path, videos)


def evaluate_many(
    scenario: str,
    policies: Sequence[str],
    episodes: int = 10,
    workers: int = 1,
    seed: int = 0,
    overrides: Sequence[str] = (),
    out_dir: Path | None = None,
    video: bool = False,
    progress: Callable[[int, int], None] | None = None,
    backend: str = "local",
    address: str | None = None,
) -> tuple[Path, dict]:
    """:func:`evaluate` each policy with the same seeds into ``OUT/<label>/``; write and return
    ``OUT/comparison.json`` (:func:`melacli.eval.compare.compare`). ``backend`` ``ray``: one
    Ray (local or at ``address``) serves every policy's episodes."""
    from melacli.checkpoint import atomic_write_json
    from melacli.eval.compare import compare, policy_label

    if backend == "ray":
        from melacli.raycluster import require_ray

        require_ray()  # before the output folder is made
    select(scenario, overrides)  # a bad scenario or --set fails before any episode
    for p in policies:
        load_any_policy(p)
    out = Path(out_dir) if out_dir is not None else default_out_dir(scenario)
    prepare_output_dir(out, "--out")
    taken: set[str] = set()
    entries = []
    with _backend_session(backend, address, workers):
        for p in policies:
            label = policy_label(p, taken)
            res = evaluate(
                scenario, p, episodes, workers, seed, overrides, out / label, video, progress,
                backend, address,
            )  # fmt: skip
            entries.append((label, res.summary))
    comparison = compare(entries) | {
        "mela_version": __version__,
        "scenario": scenario,
        "seed": seed,
        "episodes": episodes,
    }
    path = out / "comparison.json"
    atomic_write_json(path, comparison)
    return path, comparison


def _backend_session(backend: str, address: str | None, workers: int) -> Any:
    """One Ray for a whole comparison (``backend`` ``ray``), or nothing to hold."""
    import contextlib

    if backend != "ray":
        return contextlib.nullcontext()
    from melacli.raycluster import connected

    return connected(address, workers)
