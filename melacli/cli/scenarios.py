"""``mela scenarios list``: every test scenario of ``mela eval`` with its task, parameters
(defaults) and success rule."""

from __future__ import annotations

from typing import Annotated

import typer

from melacli.cli.console import console, table
from melacli.cli.support import user_errors

scenarios_app = typer.Typer(help="List the test scenarios of `mela eval`.", no_args_is_help=True)


@scenarios_app.command("list")
@user_errors
def scenarios_list(
    params: Annotated[
        bool, typer.Option("--params/--no-params", help="show each scenario's parameters")
    ] = True,
) -> None:
    """Each scenario: task, description, success rule and (settable with --set) parameters."""
    from melacli.eval.scenarios import SCENARIOS

    rows = []
    for name, s in SCENARIOS.items():
        p = s.params()
        values = ", ".join(f"{k}={v}" for k, v in p.model_dump().items())
        rows.append((name, s.task, s.description, s.success_rule, *([values] if params else [])))
    cols = ["scenario", "task", "description", "success rule"] + (["parameters"] if params else [])
    console.print(table("scenarios (mela eval --scenario NAME --set key=value)", cols, rows))
