"""The library's error family: what went wrong, in one line, never how the CLI exits.

The CLI (``twin.cli.app``) maps each class to an exit code and prints the message on one line;
a script catches ``TwinError`` (or one kind) and decides for itself.
"""

from __future__ import annotations


class TwinError(Exception):
    """Base of every error the library raises on purpose; the message is one line for the user."""


class InputError(TwinError):
    """A mistake in the caller's input: a value out of range, a missing or unreadable file."""


class ScenarioError(InputError):
    """A scenario (or job) file that cannot be used: names the file, the field and the range."""


class RecordingError(InputError):
    """A recording that cannot be read, written or recovered as asked."""


class NoPathError(TwinError):
    """No collision-free path (proven, or not found within a budget: the message says which)."""


class PathNotFoundError(NoPathError):
    """No path found, but none was proven impossible (a time limit, a conservative check)."""


class DriverFailure(TwinError):
    """The driver could not connect, configure or read the arm (nothing was moved)."""


class SafetyStopError(TwinError):
    """The run was stopped for safety (the arm was halted); the message names the cause."""


# The exit code a `twin` command gives for each kind of error: applied by the CLI in one place
# (``twin.cli.app.main``) and read by code that runs `twin` as a process (the paper's runs).
EXIT_USAGE = 2
EXIT_NO_PATH = 3
EXIT_SAFETY_STOP = 4
EXIT_DRIVER = 5
EXIT_NOT_FOUND = 8  # a planner that gave up (time limit): not a proof
EXIT_CODES: dict[type[TwinError], int] = {
    InputError: EXIT_USAGE,
    NoPathError: EXIT_NO_PATH,
    PathNotFoundError: EXIT_NOT_FOUND,
    SafetyStopError: EXIT_SAFETY_STOP,
    DriverFailure: EXIT_DRIVER,
}


def exit_code(error: TwinError) -> int:
    """The exit code for an error: that of its nearest class in ``EXIT_CODES`` (else usage)."""
    for cls in type(error).__mro__:
        if cls in EXIT_CODES:
            return EXIT_CODES[cls]
    return EXIT_USAGE


def check_range(
    value: float, lo: float, hi: float, *, flag: str, field: str, unit: str = ""
) -> None:
    """InputError unless ``value`` is a number in [lo, hi]; the message names the command-line
    flag and the API field (``--rate 0 Hz outside [1, 1000] (RunOptions.rate_hz)``)."""
    number = isinstance(value, int | float) and not isinstance(value, bool)
    if not number or not lo <= value <= hi:
        shown = f"{value}{' ' + unit if unit else ''}"
        raise InputError(f"--{flag} {shown} outside [{lo:g}, {hi:g}] ({field})")


def check_choice(value: object, allowed: tuple[str, ...], *, flag: str, field: str) -> None:
    """InputError unless ``value`` is one of ``allowed``, naming the flag and the API field."""
    if value not in allowed:
        raise InputError(f"--{flag} {value!r}: choose one of {', '.join(allowed)} ({field})")
