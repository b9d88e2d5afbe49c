"""The one domain exception type: user errors print one line and exit non-zero; the exit codes
every command keeps (README, "Exit codes and faults")."""

from __future__ import annotations

EXIT_OK = 0
"""Finished."""
EXIT_FAILURE = 1
"""Failed: a write failed, training diverged, a worker died, an unexpected error."""
EXIT_BAD_INPUT = 2
"""Bad input: config, option, path or file; nothing was started."""
EXIT_INTERRUPTED = 3
"""Training was interrupted (Ctrl-C, SIGTERM) and saved a checkpoint: ``--resume`` continues."""
EXIT_SIGINT = 130
"""Interrupted by Ctrl-C with nothing to resume (128 + SIGINT)."""
EXIT_SIGTERM = 143
"""Stopped by SIGTERM with nothing to resume (128 + SIGTERM)."""


class MelaError(Exception):
    """A user-facing error: bad input, missing file, wrong kind of run folder.

    The CLI prints ``str(error)`` (one line per problem, no traceback) and exits with
    ``exit_code``.
    """

    exit_code: int = 2

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C's KeyboardInterrupt so that cleanups run (see
    :func:`melacli.cli.support.user_errors`)."""
