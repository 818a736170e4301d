"""Diagnostics on stderr through :mod:`logging`; results stay on stdout.

One handler on the root logger, level from ``hmvfas -v/-q`` (INFO by default, DEBUG with ``-v``, WARNING with
``-q``, ERROR with ``-qq``). The level travels to child processes (``hmvfas run`` starts two) in the environment
variable ``HMVFAS_LOG_LEVEL``, so a child configured with :func:`configure_logging` follows the parent. A line
reads ``hmvfas ROLE: message`` where ROLE names the process (``vision``, ``control``) or is left out.
"""

from __future__ import annotations

import logging
import os
import sys

LEVEL_ENV = "HMVFAS_LOG_LEVEL"
_HANDLER_NAME = "hmvfas-stderr"


def level_from_flags(verbose: int, quiet: int) -> int:
    """``-v`` count and ``-q`` count -> a logging level (quiet wins)."""
    if quiet:
        return logging.WARNING if quiet == 1 else logging.ERROR
    return logging.DEBUG if verbose else logging.INFO


def configure_logging(level: int | None = None, role: str | None = None) -> int:
    """Install (or replace) the one stderr handler; ``level`` None reads ``$HMVFAS_LOG_LEVEL`` (default INFO).

    Returns the level in force. ``role`` names the process in every line (``hmvfas vision: ...``).
    """
    if level is None:
        named = logging.getLevelName(os.environ.get(LEVEL_ENV, "INFO").upper())
        level = named if isinstance(named, int) else logging.INFO
    os.environ[LEVEL_ENV] = logging.getLevelName(level)
    root = logging.getLogger()
    for h in [h for h in root.handlers if h.get_name() == _HANDLER_NAME]:
        root.removeHandler(h)
    handler = logging.StreamHandler(sys.stderr)
    handler.set_name(_HANDLER_NAME)
    handler.setFormatter(logging.Formatter(f"hmvfas {role}: %(message)s" if role else "hmvfas: %(message)s"))
    root.addHandler(handler)
    root.setLevel(level)
    return level
