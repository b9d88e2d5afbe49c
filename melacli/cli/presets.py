"""``mela presets list|show``: the configuration presets and their resolved values."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from melacli.cli.console import console, table
from melacli.cli.support import SetOpt, user_errors
from melacli.errors import MelaError

presets_app = typer.Typer(help="List and show configuration presets.", no_args_is_help=True)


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
