"""The one domain exception type: user errors print one line and exit non-zero."""

from __future__ import annotations


class MelaError(Exception):
    """A user-facing error: bad input, missing file, wrong kind of run folder.

    The CLI prints ``str(error)`` (one line per problem, no traceback) and exits with
    ``exit_code``.
    """

    exit_code: int = 2

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code
