"""The one door to Eclipse SUMO: the only module of the project that imports ``libsumo``, ``traci`` or ``sumo``
(the ``hmvfas[sumo]`` extra: eclipse-sumo, libsumo, sumolib, pinned in pyproject.toml).

:func:`start` starts a simulation in-process through libsumo, or through TraCI (a ``sumo`` process on a local
socket) where libsumo cannot be imported or ``[sumo] traci = true``; both expose the same API (``vehicle``,
``simulation``, ...), returned as one handle. libsumo runs one simulation per process: a second :func:`start`
while one runs is refused.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from control.errors import ControlError

log = logging.getLogger("hmvfas.sumo")

SUMO_VERSION = "1.28.0"  # the version the tests run against (pyproject.toml's [sumo] pins it)
INSTALL_HINT = f"pip install 'hmvfas[sumo]' (eclipse-sumo, libsumo and sumolib {SUMO_VERSION})"


def missing() -> str | None:
    """None when SUMO is installed, otherwise the one-line reason and how to install it."""
    try:
        _sumo_home()
    except ControlError as exc:
        return str(exc)
    return None


def _sumo_home() -> Path:
    try:
        # lazy: SUMO (optional: hmvfas[sumo])
        import sumo  # eclipse-sumo's wheel: the binaries and data under sumo.SUMO_HOME
    except ImportError:
        raise ControlError(f"--plant sumo needs Eclipse SUMO: {INSTALL_HINT}") from None
    return Path(sumo.SUMO_HOME)


def binary(name: str) -> str:
    """Path of a SUMO tool (``sumo``, ``netconvert``) of the installed eclipse-sumo wheel."""
    path = _sumo_home() / "bin" / name
    if not path.exists():
        found = shutil.which(name)
        if found is None:
            raise ControlError(f"SUMO's {name} is missing from {path.parent}: reinstall with {INSTALL_HINT}")
        return found
    return str(path)


def _libsumo() -> Any | None:
    try:
        # libsumo prints a pyarrow version note on stdout at import (SUMO's parquet output, unused here):
        # kept off stdout so --json stays JSON
        quiet = io.StringIO()
        with contextlib.redirect_stdout(quiet):
            # lazy: SUMO (optional: hmvfas[sumo])
            import libsumo
        if quiet.getvalue().strip():
            log.debug("libsumo: %s", quiet.getvalue().strip())
        return libsumo
    except ImportError:
        return None


def _first_error(error_log: Path | None) -> str | None:
    if error_log is None or not error_log.exists():
        return None
    for line in error_log.read_text(encoding="utf-8", errors="replace").splitlines():
        if line.startswith("Error:"):
            return line[len("Error:") :].strip()
    return None


@contextlib.contextmanager
def _stderr_into(path: Path | None) -> Iterator[None]:
    """File descriptor 2 into ``path`` while SUMO starts: SUMO's native code prints its errors on stderr besides
    its ``--error-log`` (a failed start is then one line of ours, naming SUMO's first error). A TraCI child
    keeps the redirection for its lifetime. Called before the controller starts its threads."""
    if path is None:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with path.open("ab") as f:
            os.dup2(f.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def start(args: list[str], use_traci: bool = False, error_log: Path | None = None) -> Any:
    """Start SUMO with command-line ``args`` (without the binary); returns the API handle (libsumo or traci).
    ``error_log``: SUMO's messages go to this file instead of stderr; a failed start names its first error."""
    # the project's own files are written by its code: no schema validation (it would look for SUMO_HOME)
    cmd = [binary("sumo"), "--xml-validation", "never", *args]
    if error_log is not None:
        cmd += ["--error-log", str(error_log)]
    lib = None if use_traci else _libsumo()
    try:
        if lib is not None:
            if lib.isLoaded():
                raise ControlError("a SUMO simulation already runs in this process (libsumo runs one at a time)")
            with _stderr_into(error_log):
                lib.start(cmd)
            return lib
        # lazy: SUMO (optional: hmvfas[sumo])
        import traci

        quiet = io.StringIO()  # traci prints its connection retries on stdout
        with contextlib.redirect_stdout(quiet), _stderr_into(error_log):
            traci.start(cmd, stdout=subprocess.DEVNULL)
        if quiet.getvalue().strip():
            log.debug("traci: %s", quiet.getvalue().strip())
        return traci
    except ControlError:
        raise
    except Exception as exc:  # libsumo raises its own error types; traci FatalTraCIError
        why = _first_error(error_log) or str(exc).strip() or type(exc).__name__
        raise ControlError(f"SUMO did not start: {why}") from None


def close(api: Any) -> None:
    """End the simulation (idempotent)."""
    with contextlib.suppress(Exception):
        api.close()
