"""``mela export`` and ``mela analyze tsne | gating | spectrum``: declarations only.

Wire into the main app with ``register(app)``. Heavy libraries are imported inside the commands.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from melacli.cli.console import console, table
from melacli.cli.support import user_errors
from melacli.errors import MelaError

RunArg = Annotated[Path, typer.Argument(help="run folder or policy.pt")]
GatedRunArg = Annotated[
    Path,
    typer.Argument(help="run folder, policy.pt or a shipped policy's name (default: mela)"),
]
OutDirOpt = Annotated[
    Path | None, typer.Option("--out", help="output folder (default: RUN/analysis)")
]
TracesOpt = Annotated[
    Path | None,
    typer.Option("--traces", help="read states from this eval HDF5 instead of rolling out"),
]
EpisodesOpt = Annotated[int, typer.Option(min=1, help="scripted episodes")]
SecondsOpt = Annotated[float, typer.Option(min=0.2, help="length of each episode (s)")]
SeedOpt = Annotated[int, typer.Option(help="seed of the resets (and of the t-SNE)")]
PushOpt = Annotated[
    float, typer.Option("--push-n", min=0.0, help="lateral push on the trunk (N); 0: none")
]
PushAtOpt = Annotated[float, typer.Option("--push-at", min=0.0, help="push onset (s)")]
PlotsOpt = Annotated[bool, typer.Option("--plots/--no-plots", help="write PNG figures")]


@contextlib.contextmanager
def _progress() -> Iterator[Callable[[str, int, int], None]]:
    """A ``progress(stage, done, total)`` callback drawing one rich bar per stage."""
    from rich.progress import BarColumn, Progress, TaskProgressColumn, TimeElapsedColumn

    bars = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        TaskProgressColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )
    tasks: dict[str, Any] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = bars.add_task(stage, total=max(total, 1))
        bars.update(tasks[stage], completed=done, total=max(total, 1))

    with bars:
        yield update


def _scenario(episodes: int, seconds: float, seed: int, push_n: float, push_at: float) -> Any:
    import math

    from melacli.analysis.rollout import Scenario

    for name, v in (("--seconds", seconds), ("--push-n", push_n), ("--push-at", push_at)):
        if not math.isfinite(v):
            raise MelaError(f"{name}: {v} is not a finite number (give a finite value)")
    if not 0 < seconds <= 600:
        raise MelaError(f"--seconds: {seconds} must be above 0 and at most 600")
    return Scenario(episodes=episodes, seconds=seconds, seed=seed, push_n=push_n, push_at_s=push_at)


def _wrote(paths: list[Path]) -> None:
    for p in paths:
        console.print(f"wrote {p}")


def register(app: typer.Typer) -> None:
    """Add ``export`` and the ``analyze`` sub-app (``tsne``, ``gating``, ``spectrum``)."""
    analyze_app = typer.Typer(
        help="The paper's analyses of a policy (Fig. 4, S12, S21, S24, table S1) to HDF5 + PNG.",
        no_args_is_help=True,
    )
    app.add_typer(analyze_app, name="analyze")

    @app.command("export")
    @user_errors
    def export(
        run: RunArg,
        format: Annotated[str, typer.Option("--format", help="onnx | torchscript | npz")] = "onnx",
        out: Annotated[
            Path | None, typer.Option(help="exported file (default: RUN/export/policy.<ext>)")
        ] = None,
        with_gate: Annotated[
            bool, typer.Option("--with-gate", help="also output the gate weights (mela, moe)")
        ] = False,
        observations: Annotated[
            int, typer.Option(min=1000, help="rollout observations of the parity check")
        ] = 1000,
        seed: Annotated[int, typer.Option(help="seed of the parity rollouts")] = 0,
        check: Annotated[
            Path | None,
            typer.Option(help="only check this existing export against RUN; write nothing"),
        ] = None,
    ) -> None:
        """Export the deterministic policy as one file plus a sidecar JSON, parity-checked."""
        from melacli import export as ex
        from melacli.checkpoint import read_json

        with _progress() as progress:
            if check is not None:
                res = ex.verify_export(
                    check, source=run, n_obs=observations, seed=seed, progress=progress
                )
                paths: list[Path] = []
            else:
                paths = ex.export_policy(
                    run, format, out, with_gate, n_obs=observations, seed=seed, progress=progress
                )
                res = ex.ParityResult(**read_json(paths[1])["parity"])
        g = "" if res.gate_max_abs_error is None else f", gate {res.gate_max_abs_error:.2g}"
        console.print(
            f"parity: max |exported - torch| action {res.max_abs_error:.2g}{g} on "
            f"{res.n_observations} rollout observations (tolerance {res.tolerance:g}): ok"
        )
        _wrote(paths)

    @analyze_app.command("tsne")
    @user_errors
    def analyze_tsne(
        run: GatedRunArg = Path("mela"),
        out: OutDirOpt = None,
        traces: TracesOpt = None,
        episodes: EpisodesOpt = 6,
        seconds: SecondsOpt = 12.0,
        seed: SeedOpt = 0,
        push_n: PushOpt = 600.0,
        push_at: PushAtOpt = 7.0,
        max_samples: Annotated[int, typer.Option(min=10, help="points per embedding")] = 5000,
        perplexity: Annotated[float, typer.Option(min=2.0)] = 30.0,
        method: Annotated[str, typer.Option(help="opentsne | sklearn")] = "opentsne",
        jobs: Annotated[int, typer.Option(min=1, help="t-SNE threads")] = 1,
        plots: PlotsOpt = True,
    ) -> None:
        """t-SNE of the gate outputs (Fig. 4B-C) and the experts' actions (Fig. 4D-E)."""
        from melacli.analysis import tsne

        opts = tsne.TsneOptions(method, max_samples, perplexity, seed, jobs)
        sc = _scenario(episodes, seconds, seed, push_n, push_at)
        with _progress() as progress:
            paths = tsne.analyze(run, out, sc, traces, opts, plots, progress)
        _wrote(paths)

    @analyze_app.command("gating")
    @user_errors
    def analyze_gating(
        run: GatedRunArg = Path("mela"),
        out: OutDirOpt = None,
        traces: TracesOpt = None,
        episodes: EpisodesOpt = 6,
        seconds: SecondsOpt = 12.0,
        seed: SeedOpt = 0,
        push_n: PushOpt = 600.0,
        push_at: PushAtOpt = 7.0,
        plots: PlotsOpt = True,
    ) -> None:
        """Expert-by-skill activation (Fig. 4A, table S1), weights over time (fig. S12), experts
        vs synthesised output through a push (fig. S21)."""
        import h5py
        import numpy as np

        from melacli.analysis import gating
        from melacli.analysis.skills import ROMAN, SKILLS

        sc = _scenario(episodes, seconds, seed, push_n, push_at)
        with _progress() as progress:
            paths = gating.analyze(run, out, sc, traces, plots, progress)
        with h5py.File(paths[0], "r") as f:
            counts, top2 = f["skills/counts"][()], f["activation/top2"][()]
            lead, both = f["activation/dominant"][()], f["activation/in_top2"][()]
        rows = [
            (f"{r} {s}", int(c), ", ".join(str(e) for e in t if e >= 0) or "-")
            for r, s, c, t in zip(ROMAN, SKILLS, counts, top2)
        ]
        console.print(
            table("top two experts per motor skill (table S1)", ["skill", "steps", "experts"], rows)
        )
        for what, mask in (("lead a skill", lead), ("are in a skill's top two", both)):
            ids = ", ".join(str(i) for i in np.flatnonzero(mask)) or "none"
            console.print(f"{int(mask.sum())} of {len(mask)} experts {what}: {ids}")
        _wrote(paths)

    @analyze_app.command("spectrum")
    @user_errors
    def analyze_spectrum(
        run: RunArg,
        out: OutDirOpt = None,
        traces: TracesOpt = None,
        episodes: EpisodesOpt = 6,
        seconds: SecondsOpt = 12.0,
        seed: SeedOpt = 0,
        push_n: PushOpt = 0.0,
        push_at: PushAtOpt = 7.0,
        nperseg: Annotated[int, typer.Option(min=16, help="Welch segment length (steps)")] = 128,
        plots: PlotsOpt = True,
    ) -> None:
        """Normalised power spectrum of the joint references (fig. S24)."""
        import h5py
        import numpy as np

        from melacli.analysis import spectrum

        sc = _scenario(episodes, seconds, seed, push_n, push_at)
        with _progress() as progress:
            paths = spectrum.analyze(run, out, sc, traces, nperseg, plots, progress)
        with h5py.File(paths[0], "r") as f:
            names = [s.decode() for s in f["summary/signals"][()]]
            below1, belowc = f["summary/share_below_1hz"][()], f["summary/share_below_cutoff"][()]
            cutoff = float(f.attrs["filter_cutoff_hz"])
        rows = [
            (n, float(np.nanmean(below1[i])), float(np.nanmean(belowc[i])))
            for i, n in enumerate(names)
        ]
        console.print(
            table(
                "share of the non-DC power (mean over joints)",
                ["signal", "below 1 Hz", f"below {cutoff:g} Hz"],
                rows,
            )
        )
        _wrote(paths)
