"""``mela pretrain`` and ``mela cotrain``: stage 1 and stage 2 training with a live progress
report; the app registers both as top-level commands."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from melacli.cli.console import console
from melacli.cli.support import SetOpt, user_errors
from melacli.errors import EXIT_INTERRUPTED, MelaError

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
    if res.interrupted:  # a script must not take a partial run for a finished one
        raise typer.Exit(EXIT_INTERRUPTED)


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


@user_errors
def cotrain(
    fall_recovery: Annotated[
        Path,
        typer.Option(
            "--fall-recovery", help="stage-1 fall-recovery run or policy (default: the shipped one)"
        ),
    ] = Path("fall-recovery"),
    trotting: Annotated[
        Path, typer.Option(help="stage-1 trotting run or policy (default: the shipped one)")
    ] = Path("trotting"),
    architecture: Annotated[
        str | None, typer.Option(help="mela (blend parameters) | moe (blend outputs)")
    ] = None,
    experts: Annotated[int | None, typer.Option(min=2, help="number of experts N (even)")] = None,
    preset: PresetOpt = "paper",
    set_: SetOpt = None,
    runs: RunsOpt = Path("runs"),
    out: OutOpt = None,
    resume: Annotated[Path | None, typer.Option(help="continue this run folder exactly")] = None,
    init: Annotated[
        Path | None,
        typer.Option(
            help="continue this gated policy (run, file or shipped name, e.g. mela) under the "
            "new config instead of starting from the stage-1 experts; the env starts as the "
            "one it was trained in (--set init_env=defaults: the stage defaults)"
        ),
    ] = None,
    device: DeviceOpt = None,
) -> None:
    """Stage 2: co-train N experts (half from each stage-1 expert) with the gating network."""
    from melacli.train import stages as runner

    update, close = _train_report()
    try:
        if resume is not None:
            res = runner.resume(resume, device, update, expect_stage="cotrain")
        else:
            from melacli.train.runconfig import load_run_config

            extra = list(set_ or [])
            if architecture is not None:
                extra.append(f'architecture="{architecture}"')
            if experts is not None:
                extra.append(f"experts={experts}")
            cfg = load_run_config("cotrain", preset, extra, init=init)
            res = runner.cotrain(  # type: ignore[arg-type]
                cfg, fall_recovery, trotting, runs, out, device, update, init=init
            )
    finally:
        close()
    _finish(res, "cotrain")
