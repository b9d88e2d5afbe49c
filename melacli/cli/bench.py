"""``mela bench``: ``env`` (env steps/s against raw ``mj_step``) and ``learner`` (SAC
sample-updates/s) on :data:`bench_app`; ``train`` (whole-loop speed against Stable-Baselines3)
and ``memory`` (peak memory of paper-scale runs), which ``register(bench_app)`` adds."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from melacli.cli.console import console, table
from melacli.cli.support import SetOpt, user_errors


def _save_bench(out: Path | None, name: str, rows: list[dict[str, Any]]) -> None:
    if out is not None:
        from melacli import __version__
        from melacli.checkpoint import atomic_write_json

        atomic_write_json(out, {"bench": name, "version": __version__, "rows": rows})
        console.print(f"wrote {out}")


bench_app = typer.Typer(help="Speed benchmarks (ratios measured in one run).", no_args_is_help=True)


@bench_app.command("env")
@user_errors
def bench_env_cmd(
    task: Annotated[str, typer.Option(help="task whose env is timed")] = "trotting",
    n_envs: Annotated[int, typer.Option(min=1, help="environments in the batch")] = 8,
    repeats: Annotated[int, typer.Option(min=1, help="interleaved repeats (median)")] = 5,
    seconds: Annotated[float, typer.Option(min=0.1, help="seconds per measurement")] = 1.0,
    out: Annotated[Path | None, typer.Option(help="also write the rows as JSON")] = None,
) -> None:
    """Policy steps/s of the env against raw mj_step(nstep=40), 1 and 2 threads, same run."""
    from melacli.bench.env import bench_env
    from melacli.env.tasks import get_task

    get_task(task)
    with console.status("timing environments..."):
        rows = bench_env(task, n_envs=n_envs, repeats=repeats, seconds=seconds)
    cols = ["name", "threads", "n_envs", "steps_per_s", "ratio", "cpu", "spread", "target"]
    console.print(
        table(f"bench env: {task}, {repeats} repeats", cols, [[r[c] for c in cols] for r in rows])
    )
    _save_bench(out, "env", rows)


@bench_app.command("randomize")
@user_errors
def bench_randomize_cmd(
    task: Annotated[str, typer.Option(help="task whose env is timed")] = "trotting",
    n_envs: Annotated[int, typer.Option(min=1, help="environments in the batch")] = 8,
    repeats: Annotated[int, typer.Option(min=1, help="interleaved repeats (median)")] = 5,
    seconds: Annotated[float, typer.Option(min=0.1, help="seconds per measurement")] = 1.0,
    episode_s: Annotated[
        float, typer.Option(min=0.2, help="episode length (s): resets draw the randomisation")
    ] = 10.0,
    out: Annotated[Path | None, typer.Option(help="also write the rows as JSON")] = None,
) -> None:
    """Env steps/s with domain randomisation, the motor envelope and the training terrain on,
    against off."""
    from melacli.bench.randomize import bench_randomize
    from melacli.env.tasks import get_task

    get_task(task)
    with console.status("timing randomisation..."):
        rows = bench_randomize(
            task, n_envs=n_envs, repeats=repeats, seconds=seconds, episode_s=episode_s
        )
    cols = ["name", "n_envs", "steps_per_s", "ratio", "physics_us", "other_us", "other_ratio"]
    console.print(
        table(
            f"bench randomize: {task}, {episode_s:g} s episodes, {repeats} repeats",
            cols,
            [[r[c] for c in cols] for r in rows],
        )
    )
    _save_bench(out, "randomize", rows)


@bench_app.command("learner")
@user_errors
def bench_learner_cmd(
    repeats: Annotated[int, typer.Option(min=1, help="round-robin repeats (median)")] = 3,
    seconds: Annotated[float, typer.Option(min=0.2, help="seconds per measurement")] = 2.0,
    experts: Annotated[int, typer.Option(min=2, help="experts of the MELA/MoE actors")] = 8,
    threads: Annotated[int | None, typer.Option(min=1, help="torch threads (default: all)")] = None,
    device: Annotated[str, typer.Option(help="cpu or cuda")] = "cpu",
    out: Annotated[Path | None, typer.Option(help="also write the rows as JSON")] = None,
) -> None:
    """Sample-updates/s of one SAC update: plain fp32 batch 256 vs mela's expert, MELA, MoE."""
    from melacli.bench.learner import bench_learner

    with console.status("timing SAC updates...") as status:
        rows = bench_learner(
            repeats=repeats,
            seconds=seconds,
            device=device,
            experts=experts,
            threads=threads,
            progress=lambda msg: status.update(msg),
        )
    cols = [
        "name",
        "arch",
        "batch",
        "dtype",
        "updates_per_s",
        "sample_updates_per_s",
        "ratio",
        "cost_vs_expert",
    ]
    console.print(table(f"bench learner ({device})", cols, [[r[c] for c in cols] for r in rows]))
    _save_bench(out, "learner", rows)


def register(bench_app: typer.Typer) -> None:
    """Add the ``train`` and ``memory`` commands to ``bench_app`` (needs nothing from
    ``melacli.cli``: may be called anywhere in it)."""

    @bench_app.command("train")
    @user_errors
    def bench_train_cmd(
        samples: Annotated[int, typer.Option(min=1, help="samples per run")] = 20_000,
        warmup: Annotated[int, typer.Option(min=0, help="random-action samples first")] = 2_000,
        stage: Annotated[str, typer.Option(help="fall-recovery or trotting")] = "fall-recovery",
        preset: Annotated[str, typer.Option(help="preset of the fast mela row")] = "fast",
        overrides: SetOpt = None,
        repeats: Annotated[int, typer.Option(min=1, help="interleaved rounds (median)")] = 1,
        sb3: Annotated[
            bool, typer.Option("--sb3/--no-sb3", help="also time Stable-Baselines3 SAC")
        ] = True,
        sb3_threads: Annotated[
            int | None,
            typer.Option(min=1, help="torch threads of the SB3 run [default: torch's, all cores]"),
        ] = None,
        reference_env: Annotated[
            bool,
            typer.Option(
                "--reference-env/--no-reference-env",
                help="also time the preset with the env chain before the batch path "
                "(per-env LocomotionEnv.step, pickled IPC): a before/after ratio in one run",
            ),
        ] = False,
        plain: Annotated[
            bool, typer.Option("--plain/--no-plain", help="also time the paper's plain loop")
        ] = True,
        out: Annotated[Path | None, typer.Option(help="also write the rows as JSON")] = None,
    ) -> None:
        """Samples/s of mela's pretrain loop (preset and plain settings) vs SB3 SAC, same env,
        same networks, same samples; each run in its own process."""
        from melacli.bench.train import bench_train

        with console.status("timing training loops...") as status:
            rows = bench_train(
                samples=samples,
                warmup=warmup,
                stage=stage,
                preset=preset,
                overrides=overrides,
                repeats=repeats,
                include_sb3=sb3,
                sb3_threads=sb3_threads,
                progress=lambda msg: status.update(msg),
                reference_env=reference_env,
                include_plain=plain,
            )
        cols = [
            "name",
            "samples_per_s",
            "ratio",
            "sample_updates_per_sample",
            "cpu",
            "main_cpu_ms_per_step",
            "worker_cpu_ms_per_step",
            "peak_rss_mb",
            "wall_s",
            "target",
        ]
        title = (
            f"bench train: {stage}, {samples:,} samples ({warmup:,} warm-up), {repeats} round(s)"
        )
        console.print(table(title, cols, [[r[c] for c in cols] for r in rows]))
        for r in rows:
            console.print(f"{r['name']}: {r['settings']}", highlight=False)
            if r.get("ratio_to_reference_env") is not None:
                console.print(
                    f"{r['name']} / reference env: {r['ratio_to_reference_env']:.3f}x",
                    highlight=False,
                )
        _save_bench(out, "train", rows)

    @bench_app.command("memory")
    @user_errors
    def bench_memory_cmd(
        fill: Annotated[int, typer.Option(min=0, help="transitions put in the replay")] = 1_000_000,
        steps: Annotated[int, typer.Option(min=1, help="samples of the real loop after")] = 400,
        experts: Annotated[int, typer.Option(min=2, help="stage-2 experts (even)")] = 8,
        overrides: SetOpt = None,
        cotrain: Annotated[
            bool, typer.Option("--cotrain/--no-cotrain", help="also measure stage 2")
        ] = True,
        out: Annotated[Path | None, typer.Option(help="also write the rows as JSON")] = None,
    ) -> None:
        """Peak resident memory of stage 1 (full 1e6 replay) and stage 2 (eight MELA experts),
        each in its own process, against the 2 GiB / 3 GiB targets."""
        from melacli.bench.memory import bench_memory

        with console.status("measuring memory...") as status:
            rows = bench_memory(
                fill=fill,
                steps=steps,
                experts=experts,
                overrides=overrides,
                include_cotrain=cotrain,
                progress=lambda msg: status.update(msg),
            )
        cols = [
            "name",
            "replay_capacity",
            "replay_mb",
            "rss_built_mb",
            "rss_filled_mb",
            "peak_loop_mb",
            "peak_rss_mb",
            "env_worker_peak_mb",
            "total_peak_mb",
            "target_mb",
            "ok",
        ]
        console.print(table("bench memory (MiB)", cols, [[r[c] for c in cols] for r in rows]))
        _save_bench(out, "memory", rows)
