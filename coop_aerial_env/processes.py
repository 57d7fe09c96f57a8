"""Small helpers for the package's worker processes (the vector env's and the evaluation's); imports
nothing heavy, so that a parent can report on its workers before PyBullet is loaded."""

from __future__ import annotations

import signal


def describe_exit(exitcode: int | None) -> str:
    """'killed by signal 9 (SIGKILL)' or 'exit status 3' for a process's exit code."""
    if exitcode is None:
        return "its pipe closed, no exit code yet"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "unknown signal"
        return f"killed by signal {-exitcode} ({name})"
    return f"exit status {exitcode}"
