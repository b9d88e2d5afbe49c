"""The ``mela`` command line: each command declares its options and calls one runner.

Heavy libraries (torch, mujoco) are imported inside the commands so ``mela --help`` is instant.
User errors (MelaError) print one line per problem and exit non-zero, without a traceback.
"""

from __future__ import annotations

from typing import Annotated

import typer

from melacli import __version__
from melacli.cli.bench import bench_app
from melacli.cli.console import console
from melacli.cli.env import env_app
from melacli.cli.presets import presets_app
from melacli.cli.scenarios import scenarios_app
from melacli.cli.sweep import sweep
from melacli.cli.train import cotrain, pretrain

app = typer.Typer(
    name="mela",
    help="MELA: multi-expert learning of adaptive legged locomotion on MuJoCo.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(presets_app, name="presets")
app.add_typer(env_app, name="env")
app.add_typer(bench_app, name="bench")
app.add_typer(scenarios_app, name="scenarios")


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


app.command()(pretrain)
app.command()(cotrain)
app.command()(sweep)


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
