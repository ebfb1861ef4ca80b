"""User-facing errors: one line on stderr and a non-zero exit, never a traceback."""

from __future__ import annotations


class UserError(Exception):
    """A mistake in the user's input (file, field, value) or a refused request.

    ``exit_code`` is 2 for bad input; commands use other codes for answers such as
    "no path" (3) or a safety stop (4).
    """

    exit_code = 2

    def __init__(self, message: str, exit_code: int | None = None) -> None:
        super().__init__(message)
        if exit_code is not None:
            self.exit_code = exit_code


EXIT_NO_PATH = 3
EXIT_SAFETY_STOP = 4
