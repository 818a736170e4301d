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
import shutil
import subprocess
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
            import libsumo
        if quiet.getvalue().strip():
            log.debug("libsumo: %s", quiet.getvalue().strip())
        return libsumo
    except ImportError:
        return None


def start(args: list[str], use_traci: bool = False) -> Any:
    """Start SUMO with command-line ``args`` (without the binary); returns the API handle (libsumo or traci)."""
    # the project's own files are written by its code: no schema validation (it would look for SUMO_HOME)
    cmd = [binary("sumo"), "--xml-validation", "never", *args]
    lib = None if use_traci else _libsumo()
    try:
        if lib is not None:
            if lib.isLoaded():
                raise ControlError("a SUMO simulation already runs in this process (libsumo runs one at a time)")
            lib.start(cmd)
            return lib
        import traci

        quiet = io.StringIO()  # traci prints its connection retries on stdout
        with contextlib.redirect_stdout(quiet):
            traci.start(cmd, stdout=subprocess.DEVNULL)
        if quiet.getvalue().strip():
            log.debug("traci: %s", quiet.getvalue().strip())
        return traci
    except ControlError:
        raise
    except Exception as exc:  # libsumo raises its own error types; traci FatalTraCIError
        raise ControlError(f"SUMO did not start: {str(exc).strip() or type(exc).__name__}") from None


def close(api: Any) -> None:
    """End the simulation (idempotent)."""
    with contextlib.suppress(Exception):
        api.close()
