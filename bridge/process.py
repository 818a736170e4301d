"""What every child process of ``hmvfas run`` does the same way: follow its parent."""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable

from bridge.errors import BridgeError

log = logging.getLogger("hmvfas.process")


def check_parent(pid: int | None) -> None:
    """Raise :class:`BridgeError` when ``pid`` is no longer this process's parent (the parent ``hmvfas run``
    died and the child was re-parented); nothing when ``pid`` is None (the process was started alone)."""
    if parent_gone(pid):
        raise BridgeError("the parent `hmvfas run` process is gone")


def parent_gone(pid: int | None) -> bool:
    """True when ``pid`` was given and is no longer this process's parent."""
    return pid is not None and os.getppid() != pid


def watch_parent(pid: int | None, on_gone: Callable[[], None], period_s: float = 0.5) -> threading.Thread | None:
    """Call ``on_gone`` once, from a daemon thread, when the parent ``pid`` is gone (checked every
    ``period_s``); for a loop that may wait a long time between its own :func:`check_parent` calls.
    None (no thread) when ``pid`` is None."""
    if pid is None:
        return None

    def run() -> None:
        while not parent_gone(pid):
            time.sleep(period_s)
        log.warning("parent process %d is gone: stopping", pid)
        on_gone()

    thread = threading.Thread(target=run, name="parent-watch", daemon=True)
    thread.start()
    return thread
