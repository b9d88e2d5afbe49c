"""``mela sweep``: seed (and setting) sweeps of ``pretrain``/``cotrain`` runs on Ray, with a live
progress table and the summary tables; the runner is :func:`melacli.sweep.runner.run_sweep`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from melacli.cli.console import console, table
from melacli.cli.support import SetOpt, user_errors
from melacli.errors import EXIT_FAILURE, EXIT_INTERRUPTED, MelaError


def _split(items: list[str] | None) -> list[str]:
    from melacli.sweep.spec import split_values

    return [v for item in items or [] for v in split_values(item)]


def _spec_from_flags(
    command: str | None,
    stage: str | None,
    seeds: str | None,
    preset: list[str] | None,
    architecture: list[str] | None,
    grid: list[str] | None,
    set_: list[str] | None,
    fall_recovery: Path | None,
    trotting: Path | None,
    device: str | None,
    cpus_per_run: float | None,
) -> Any:
    """The spec the flags give, or None when no sweep is given (re-run the one in --out)."""
    from melacli.sweep.spec import make_spec, parse_grid, parse_seeds

    given = [seeds, preset, architecture, grid, set_, fall_recovery, trotting, device]
    if command is None:
        if any(v for v in given) or cpus_per_run is not None:
            raise MelaError("command: give pretrain STAGE or cotrain before the sweep's options")
        return None
    if command not in ("pretrain", "cotrain"):
        raise MelaError(f"command: '{command}' unknown; choose pretrain or cotrain")
    if command == "pretrain" and stage not in ("fall-recovery", "trotting"):
        raise MelaError(
            f"stage: '{stage}' unknown; give mela sweep pretrain fall-recovery|trotting"
        )
    if command == "cotrain" and stage is not None:
        raise MelaError(f"stage: cotrain takes no stage (got '{stage}')")
    if command == "pretrain" and (architecture or fall_recovery or trotting):
        raise MelaError("--architecture/--fall-recovery/--trotting: only for mela sweep cotrain")
    if seeds is None:
        raise MelaError("--seeds: required; give e.g. --seeds 0,1,2")
    data: dict[str, Any] = {
        "command": command,
        "stage": stage or "cotrain",
        "seeds": parse_seeds(seeds),
        "presets": _split(preset) or ["paper"],
        "architectures": _split(architecture),
        "grid": parse_grid(grid or []),
        "overrides": list(set_ or []),
        "device": device,
        "cpus_per_run": cpus_per_run,
    }
    if fall_recovery is not None:
        data["fall_recovery"] = str(fall_recovery)
    if trotting is not None:
        data["trotting"] = str(trotting)
    return make_spec(data)


@user_errors
def sweep(
    command: Annotated[
        str | None, typer.Argument(help="pretrain | cotrain (leave out to resume --out)")
    ] = None,
    stage: Annotated[str | None, typer.Argument(help="pretrain: fall-recovery | trotting")] = None,
    seeds: Annotated[str | None, typer.Option(help="seeds, e.g. 0,1,2 or 0-4")] = None,
    preset: Annotated[
        list[str] | None, typer.Option(help="preset(s): one setting each (repeat or a,b)")
    ] = None,
    architecture: Annotated[
        list[str] | None, typer.Option(help="cotrain: mela, moe (one setting each)")
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option(help="dotted.key=v1,v2: one setting per value (repeatable: the product)"),
    ] = None,
    set_: SetOpt = None,
    fall_recovery: Annotated[
        Path | None, typer.Option("--fall-recovery", help="cotrain: stage-1 fall-recovery run")
    ] = None,
    trotting: Annotated[Path | None, typer.Option(help="cotrain: stage-1 trotting run")] = None,
    spec: Annotated[
        Path | None, typer.Option(help="the sweep as a TOML file instead of the flags above")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(help="sweep folder (default sweeps/sweep-<stage>-<time>); re-run resumes"),
    ] = None,
    address: Annotated[
        str | None,
        typer.Option(envvar="RAY_ADDRESS", help="Ray cluster (host:port or auto); default: local"),
    ] = None,
    cpus: Annotated[
        int | None, typer.Option(min=1, help="CPUs of the local Ray (default: all)")
    ] = None,
    cpus_per_run: Annotated[
        float | None,
        typer.Option(min=0.01, help="CPUs each run declares (default: env workers + 1 learner)"),
    ] = None,
    device: Annotated[str | None, typer.Option(help="torch device of every run")] = None,
    summary_only: Annotated[
        bool, typer.Option("--summary-only", help="only rebuild the summary of --out")
    ] = False,
) -> None:
    """Seed sweeps: a grid of pretrain or cotrain runs as Ray tasks, then their summary.

    Each run is an ordinary run folder under OUT/runs; the summary across seeds goes to
    OUT/summary.json and OUT/learning_curves.png. The same command (or --out alone) resumes.
    """
    from melacli.sweep.folder import default_folder, open_sweep

    flags = _spec_from_flags(
        command,
        stage,
        seeds,
        preset,
        architecture,
        grid,
        set_,
        fall_recovery,
        trotting,
        device,
        cpus_per_run,
    )
    the_spec = flags
    if spec is not None:
        if flags is not None:
            raise MelaError("--spec: give the sweep as a TOML file or as flags, not both")
        from melacli.sweep.spec import load_spec_toml

        the_spec = load_spec_toml(spec)
    if the_spec is None and out is None:
        raise MelaError(
            "sweep: nothing to run; give e.g. mela sweep pretrain fall-recovery --seeds 0,1 "
            "(or --out DIR to resume a sweep)"
        )
    if summary_only:
        if out is None:
            raise MelaError("--summary-only: give the sweep's --out")
        from melacli.sweep.summary import write_summary

        sw = open_sweep(out, None)
        _print_summary(write_summary(sw), sw.folder)
        return
    from melacli.raycluster import require_ray

    require_ray()  # before a folder is made: without the extra nothing is left behind
    folder = out if out is not None else default_folder(the_spec)
    sw = open_sweep(folder, the_spec)
    from melacli.sweep.runner import run_sweep

    console.print(f"sweep folder: {sw.folder} ({len(sw.runs)} runs)")
    view = SweepProgress()
    try:
        res = run_sweep(sw, address, cpus, view.update)
    finally:
        view.close()
    _print_summary(res.summary, sw.folder)
    for r in res.failed:
        console.print(f"[red]failed[/] {r.name}: {r.error}", highlight=False, soft_wrap=True)
    if res.interrupted:
        console.print(f"interrupted; saved. Continue with: mela sweep --out {sw.folder}")
        raise typer.Exit(EXIT_INTERRUPTED)
    if res.failed:
        raise typer.Exit(EXIT_FAILURE)


class SweepProgress:
    """The progress table of a sweep: a rich live table on a terminal, one line per change of
    a run's state otherwise."""

    COLUMNS = ("run", "state", "samples", "samples/s", "eval return", "eval success", "host")

    def __init__(self) -> None:
        self.live: Any = None
        self.states: dict[str, str] = {}

    def update(self, runs: list[Any]) -> None:
        if not console.is_terminal:
            for r in runs:
                if self.states.get(r.name) != r.state:
                    self.states[r.name] = r.state
                    console.print(f"{r.name}: {r.state} ({r.samples}/{r.total} samples)")
            return
        from rich.live import Live

        t = table("sweep", self.COLUMNS, [self._row(r) for r in runs])
        if self.live is None:
            self.live = Live(t, console=console, refresh_per_second=2)
            self.live.start()
        else:
            self.live.update(t)

    @staticmethod
    def _row(r: Any) -> tuple[Any, ...]:
        sps = None if r.samples_per_s is None else f"{r.samples_per_s:.0f}"
        suc = None if r.eval_success is None else f"{r.eval_success:.0%}"
        return (r.name, r.state, f"{r.samples}/{r.total}", sps, r.eval_return, suc, r.host)

    def close(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None


def _num(m: dict[str, Any], key: str) -> str:
    s = m.get(key) or {}
    if s.get("mean") is None:
        return "-"
    std = "" if s.get("std") is None else f" ± {s['std']:.3g}"
    return f"{s['mean']:.4g}{std} [{s['min']:.4g}, {s['max']:.4g}]"


def _print_summary(summary: dict[str, Any], folder: Path) -> None:
    """The runs' final evaluations and, per setting, mean ± std [min, max] across seeds."""
    rows = []
    for r in summary["runs"]:
        ev = r["eval"]
        rows.append(
            (
                r["name"],
                r["state"],
                r["samples"],
                ev.get("eval/return"),
                ev.get("eval/success"),
                ev.get("eval/stand_time"),
                None if r["wall_s"] is None else round(r["wall_s"] / 60, 2),
            )
        )
    cols = (
        "run",
        "state",
        "samples",
        "eval return",
        "eval success",
        "stand time (s)",
        "wall (min)",
    )
    console.print(table("runs: final evaluation", cols, rows))
    srows = [
        (
            s["setting"],
            f"{s['finished']}/{s['runs']}",
            _num(s["metrics"], "eval/return"),
            _num(s["metrics"], "eval/success"),
        )
        for s in summary["settings"]
    ]
    scols = ("setting", "finished", "eval return: mean ± std [min, max]", "eval success")
    console.print(table("settings across seeds", scols, srows))
    files = [folder / "summary.json"] + [folder / f for f in summary.get("files", {}).values()]
    console.print("wrote " + " and ".join(str(f) for f in files))
