"""Pieces every command module shares: the user-error decorator and common options."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer

from melacli.cli.console import error
from melacli.errors import MelaError

F = TypeVar("F", bound=Callable[..., Any])

SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a config value: dotted.key=value (repeatable)."),
]


def user_errors(fn: F) -> F:
    """Turn MelaError into one line per problem on stderr and a non-zero exit (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except MelaError as e:
            error(str(e))
            raise typer.Exit(e.exit_code) from None

    return wrapper  # type: ignore[return-value]
