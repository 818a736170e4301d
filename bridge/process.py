"""What the processes of ``hmvfas run`` do the same way: follow their parent, and stop on SIGINT/SIGTERM
(:class:`StopSignals`: the controller and the router)."""

from __future__ import annotations

import logging
import os
import signal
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


class StopSignals:
    """SIGINT and SIGTERM set ``event`` (a loop waiting on it stops; nothing is raised); ``by`` names the first
    reason ("SIGINT", "SIGTERM", or what :meth:`stop` was given, e.g. "parent_gone"), None until one came."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.by: str | None = None

    def install(self) -> StopSignals:
        """Install the handler for SIGINT and SIGTERM (main thread only); returns self."""
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        return self

    def stop(self, reason: str) -> None:
        """Stop for ``reason`` (kept when it is the first)."""
        if self.by is None:
            self.by = reason
        self.event.set()

    def _on_signal(self, signum: int, frame: object) -> None:
        self.stop(signal.Signals(signum).name)
