"""Output folders checked before the work starts, and the one error for a write that failed during a run.

:func:`output_dir_problem` says in one line why a path cannot become an output folder (an existing file, a
file where a parent folder should be, a folder that is not writable), so every command refuses before it
reads a frame or runs a step. :class:`OutputWriteError` is what a writer raises when the disk fills up, a
permission changes or the folder vanishes mid-run: ``hmvfas`` prints its one line and exits 1; the message
says what was kept (:func:`count_complete_rows` of a streamed CSV's work file). Stdlib only (callers raise
their own package's error with the text).
"""

from __future__ import annotations

import os
from pathlib import Path


class OutputWriteError(Exception):
    """A write to a run's outputs failed (disk full, permission, vanished folder); the message is one line."""


def describe_os_error(exc: OSError) -> str:
    """``strerror`` (e.g. "No space left on device") or the exception's text."""
    return exc.strerror or str(exc) or type(exc).__name__


def output_dir_problem(path: str | os.PathLike[str]) -> str | None:
    """Why ``path`` cannot be (or be created as) an output folder, in one line; None when it can."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        return f"output folder {p} exists and is not a folder"
    probe = p
    while not probe.exists():  # the nearest existing ancestor must be a writable folder
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if probe.exists() and not probe.is_dir():
        return f"cannot create output folder {p}: {probe} is a file"
    if probe.exists() and not os.access(probe, os.W_OK | os.X_OK):
        return f"output folder {p} is not writable ({probe}: permission denied)"
    return None


def count_complete_rows(path: Path) -> int:
    """Complete data rows of a CSV file with one header line (newline-terminated lines after the header),
    read in 1 MiB chunks (a trace of millions of rows is never held in memory)."""
    lines = 0
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 20):
            lines += chunk.count(b"\n")
    return max(lines - 1, 0)
