"""The ``mela`` command line: each command declares its options and calls one runner.

Heavy libraries (torch, mujoco) are imported inside the commands so ``mela --help`` is instant.
User errors (MelaError) print one line per problem and exit non-zero, without a traceback.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer

from melacli import __version__
from melacli.cli.console import console, table
from melacli.cli.support import SetOpt, user_errors
from melacli.errors import MelaError

F = TypeVar("F", bound=Callable[..., Any])

app = typer.Typer(
    name="mela",
    help="MELA: multi-expert learning of adaptive legged locomotion on MuJoCo.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
presets_app = typer.Typer(help="List and show configuration presets.", no_args_is_help=True)
env_app = typer.Typer(
    help="The robot environments: list them, watch a rollout.", no_args_is_help=True
)
bench_app = typer.Typer(help="Speed benchmarks (ratios measured in one run).", no_args_is_help=True)
app.add_typer(presets_app, name="presets")
app.add_typer(env_app, name="env")
app.add_typer(bench_app, name="bench")


def _version(value: bool) -> None:
    if value:
        console.print(f"mela {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """MELA on MuJoCo: pretrain experts, co-train them with a gate, evaluate, export, analyse."""


# ---------------------------------------------------------------------------------------- presets
@presets_app.command("list")
@user_errors
def presets_list() -> None:
    """List every preset as stage/name with its description."""
    from melacli.config import list_presets, preset_description

    rows = [(k, preset_description(p)) for k, p in list_presets().items()]
    console.print(table("presets", ["preset", "description"], rows))


@presets_app.command("show")
@user_errors
def presets_show(
    name: Annotated[
        str, typer.Argument(help="stage/name (e.g. fall-recovery/quick) or a .toml path")
    ],
    stage: Annotated[
        str | None, typer.Option(help="stage, when NAME is a path or a bare name")
    ] = None,
    set_: SetOpt = None,
) -> None:
    """Show a preset's resolved values (defaults filled in) with their descriptions."""
    from melacli.config import describe_model, resolve_preset
    from melacli.train.runconfig import STAGES, load_run_config

    if stage is None:
        if "/" in name and not name.endswith(".toml"):
            stage, name = name.split("/", 1)
        else:
            raise MelaError(f"--stage: needed for '{name}'; one of {', '.join(STAGES)}")
    if stage not in STAGES:
        raise MelaError(f"--stage: '{stage}' unknown; choose one of {', '.join(STAGES)}")
    path = resolve_preset(name, stage)
    cfg = load_run_config(stage, str(path), set_ or [])
    rows = describe_model(cfg)
    console.print(
        table(f"{stage}/{Path(path).stem} ({path})", ["key", "value", "description"], rows)
    )


# --------------------------------------------------------------------------------------------- env
@env_app.command("list")
@user_errors
def env_list() -> None:
    """The tasks with their gymnasium ids, observation and action layouts."""
    from melacli.env import layout, robot
    from melacli.env.tasks import TABLE_S4, TASKS

    rows = []
    for name, spec in TASKS.items():
        terms = ", ".join(k for k, v in TABLE_S4[name].items() if v)
        rows.append((name, spec.env_id, ", ".join(spec.obs_fields), spec.init, terms))
    console.print(
        table("tasks", ["task", "gymnasium id", "observes", "starts", "reward terms"], rows)
    )
    obs_rows = [(f, f"{s.start}:{s.stop}") for f, s in layout.FIELDS.items()]
    console.print(table(f"observation ({layout.OBS_DIM} floats)", ["field", "slice"], obs_rows))
    act_rows = [
        (i, n, float(lo), float(hi))
        for i, (n, lo, hi) in enumerate(zip(robot.JOINT_NAMES, robot.ACTION_LOW, robot.ACTION_HIGH))
    ]
    console.print(
        table("action: [-1, 1] -> joint reference (rad)", ["#", "joint", "low", "high"], act_rows)
    )


@env_app.command("watch")
@user_errors
def env_watch(
    task: Annotated[str, typer.Argument(help="fall-recovery | trotting | target-following")],
    actions: Annotated[
        str, typer.Option(help="stand | reference-gait | random | zero | a .npy file (T, 12)")
    ] = "reference-gait",
    out: Annotated[Path, typer.Option(help="video file (.mp4 or .gif)")] = Path("rollout.mp4"),
    seconds: Annotated[float, typer.Option(min=0.04, help="episode length (s)")] = 5.0,
    seed: Annotated[int, typer.Option(help="seed of the reset and random actions")] = 0,
    pose: Annotated[
        str | None, typer.Option(help="initial pose (gait or a fall pose name)")
    ] = None,
    width: Annotated[int, typer.Option(min=16, max=1920)] = 320,
    height: Annotated[int, typer.Option(min=16, max=1080)] = 240,
    set_: SetOpt = None,
) -> None:
    """Roll out a scripted or given action sequence and write a video, headless."""
    from melacli.config import apply_overrides
    from melacli.render import ensure_headless_gl, write_video

    ensure_headless_gl()
    from melacli.env.tasks import get_task
    from melacli.env.watch import rollout

    get_task(task)
    env_over = apply_overrides({}, set_ or [])
    env_over = env_over.get("env", env_over)
    import mujoco
    from pydantic import ValidationError

    from melacli.config import format_validation_error

    try:
        res = rollout(task, actions, seconds, seed, pose, env_over, True, width, height)
    except ValidationError as e:
        raise MelaError(format_validation_error(e, prefix="env")) from None
    except mujoco.FatalError as e:
        raise MelaError(
            f"rendering: OpenGL failed ({e}); on a headless machine set MUJOCO_GL=egl or osmesa"
        ) from None
    path = write_video(out, res["frames"], res["fps"])
    console.print(
        f"{task}: {res['steps']} steps from '{res['pose']}' ({res['end']}), "
        f"mean reward {res['rewards'].mean():.3f}, final height {res['heights'][-1]:.3f} m"
    )
    console.print(table("mean reward terms", ["term", "value"], sorted(res["terms"].items())))
    console.print(f"wrote {path}")


# ------------------------------------------------------------------------------------------- bench
def _save_bench(out: Path | None, name: str, rows: list[dict[str, Any]]) -> None:
    if out is not None:
        from melacli.checkpoint import atomic_write_json

        atomic_write_json(out, {"bench": name, "version": __version__, "rows": rows})
        console.print(f"wrote {out}")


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


# ------------------------------------------------------------------------------------ training
PresetOpt = Annotated[
    str, typer.Option("--preset", help="preset name (see `mela presets list`) or .toml")
]
DeviceOpt = Annotated[
    str | None, typer.Option(help="torch device (cpu, cuda); default: sac.device")
]
RunsOpt = Annotated[Path, typer.Option(help="folder for new run folders")]
OutOpt = Annotated[
    Path | None, typer.Option(help="exact run folder to create (default: RUNS/<stage>-<time>)")
]


def _train_report() -> tuple[Callable[[dict[str, Any]], None], Callable[[], None]]:
    """A progress callback (rich live panel on a terminal, plain lines otherwise) and a closer."""
    from melacli.cli.progress import TrainProgress

    prog = TrainProgress(console)
    return prog.update, prog.close


def _finish(res: Any, stage: str) -> None:
    ev = res.last_eval
    if res.interrupted:
        cmd = "cotrain" if stage == "cotrain" else f"pretrain {stage}"
        console.print(
            f"interrupted at {res.samples} samples; saved. "
            f"Continue with: mela {cmd} --resume {res.run_dir}"
        )
    else:
        console.print(f"finished {res.samples} samples in {res.wall_s / 60:.1f} min")
    if ev:
        console.print(
            f"last evaluation: return {ev.get('eval/return', float('nan')):.2f}, "
            f"success {ev.get('eval/success', float('nan')):.0%}"
        )
    console.print(f"run folder: {res.run_dir}")


@app.command()
@user_errors
def pretrain(
    stage: Annotated[str, typer.Argument(help="fall-recovery | trotting")],
    preset: PresetOpt = "paper",
    set_: SetOpt = None,
    runs: RunsOpt = Path("runs"),
    out: OutOpt = None,
    resume: Annotated[Path | None, typer.Option(help="continue this run folder exactly")] = None,
    device: DeviceOpt = None,
) -> None:
    """Stage 1: train a fall-recovery or trotting expert with SAC."""
    if stage not in ("fall-recovery", "trotting"):
        raise MelaError(f"stage: '{stage}' unknown; choose fall-recovery or trotting")
    from melacli.train import stages as runner

    update, close = _train_report()
    try:
        if resume is not None:
            res = runner.resume(resume, device, update, expect_stage=stage)
        else:
            from melacli.train.runconfig import load_run_config

            cfg = load_run_config(stage, preset, set_ or [])
            res = runner.pretrain(stage, cfg, runs, out, device, update)  # type: ignore[arg-type]
    finally:
        close()
    _finish(res, stage)


@app.command()
@user_errors
def cotrain(
    fall_recovery: Annotated[
        Path | None, typer.Option("--fall-recovery", help="stage-1 fall-recovery run or policy")
    ] = None,
    trotting: Annotated[Path | None, typer.Option(help="stage-1 trotting run or policy")] = None,
    architecture: Annotated[
        str | None, typer.Option(help="mela (blend parameters) | moe (blend outputs)")
    ] = None,
    experts: Annotated[int | None, typer.Option(min=2, help="number of experts N (even)")] = None,
    preset: PresetOpt = "paper",
    set_: SetOpt = None,
    runs: RunsOpt = Path("runs"),
    out: OutOpt = None,
    resume: Annotated[Path | None, typer.Option(help="continue this run folder exactly")] = None,
    device: DeviceOpt = None,
) -> None:
    """Stage 2: co-train N experts (half from each stage-1 expert) with the gating network."""
    from melacli.train import stages as runner

    update, close = _train_report()
    try:
        if resume is not None:
            res = runner.resume(resume, device, update, expect_stage="cotrain")
        else:
            if fall_recovery is None or trotting is None:
                raise MelaError("--fall-recovery and --trotting: both stage-1 runs are needed")
            from melacli.train.runconfig import load_run_config

            extra = list(set_ or [])
            if architecture is not None:
                extra.append(f'architecture="{architecture}"')
            if experts is not None:
                extra.append(f"experts={experts}")
            cfg = load_run_config("cotrain", preset, extra)
            res = runner.cotrain(cfg, fall_recovery, trotting, runs, out, device, update)  # type: ignore[arg-type]
    finally:
        close()
    _finish(res, "cotrain")


def _register_plugins() -> None:
    """Commands defined in their own modules (export, analyze, eval)."""
    from melacli.cli import analysis as cli_analysis
    from melacli.cli import bench as cli_bench
    from melacli.cli import eval as cli_eval

    cli_eval.register(app)
    cli_analysis.register(app)
    cli_bench.register(bench_app)


_register_plugins()

if __name__ == "__main__":  # pragma: no cover
    app()
