"""Pieces every command module shares: the user-error decorator and common options."""

from __future__ import annotations

import functools
import signal
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import typer

from melacli.cli.console import error
from melacli.errors import EXIT_FAILURE, EXIT_SIGINT, EXIT_SIGTERM, MelaError, Terminated

F = TypeVar("F", bound=Callable[..., Any])

SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a config value: dotted.key=value (repeatable)."),
]


def user_errors(fn: F) -> F:
    """Turn MelaError into one line per problem on stderr and a non-zero exit (no traceback).

    Also: an OSError that no layer below turned into a MelaError (a path that cannot be made
    or written) is one line and exit 1; Ctrl-C and SIGTERM (raised as
    :class:`~melacli.errors.Terminated` while the command runs) run every cleanup on the way
    out and exit 130 / 143 with one line. The training loop catches both itself and saves.
    """

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        old = _raise_on_sigterm()
        try:
            return fn(*args, **kwargs)
        except MelaError as e:
            error(str(e))
            raise typer.Exit(e.exit_code) from None
        except OSError as e:
            where = e.filename if e.filename is not None else "(file)"
            error(f"{where}: {e.strerror or type(e).__name__} (check the path and free space)")
            raise typer.Exit(EXIT_FAILURE) from None
        except KeyboardInterrupt as e:
            term = isinstance(e, Terminated)
            error(f"{'terminated' if term else 'interrupted'} before anything was saved")
            raise typer.Exit(EXIT_SIGTERM if term else EXIT_SIGINT) from None
        finally:
            if old is not None:
                signal.signal(signal.SIGTERM, old)

    return wrapper  # type: ignore[return-value]


def _raise_on_sigterm() -> Any:
    """SIGTERM raises :class:`Terminated` (the default would skip every cleanup); returns the
    previous handler, or None off the main thread."""

    def handler(signum: int, frame: Any) -> None:
        raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (e.g. a test runner's worker thread)
        return None
