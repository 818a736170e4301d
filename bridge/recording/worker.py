"""A bounded hand-off from the hot path to one logging thread.

The pipeline only enqueues (a few microseconds); JPEG encoding and ``rr.log`` run on the worker. When the
worker falls behind, the hot path never waits (policy "drop"): from half-full on, frames lose their image
(``images_dropped``); when full, droppable items are dropped whole (``items_dropped``). Items submitted with
``droppable=False`` (events, mode changes) are always kept. Policy "block" (offline runs, tests) waits
instead.
``close()`` drains everything that was accepted, so nothing accepted is lost.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, TypeVar

from bridge.recording.config import QueuePolicy

T = TypeVar("T")
_log = logging.getLogger(__name__)
_STOP = object()


@dataclass
class WorkerStats:
    """Counters of one worker (read them after ``close()`` for exact values)."""

    submitted: int = 0
    handled: int = 0
    images_dropped: int = 0
    items_dropped: int = 0
    errors: int = 0
    max_depth: int = 0
    busy_s: float = 0.0  # time the worker spent handling items, s
    last_error: str | None = None

    @property
    def mean_handle_ms(self) -> float:
        return 1000.0 * self.busy_s / self.handled if self.handled else 0.0


class LogWorker(Generic[T]):
    """One daemon thread calling ``handle(item)`` for each accepted item, in submission order."""

    def __init__(
        self,
        handle: Callable[[T], None],
        *,
        maxsize: int,
        policy: QueuePolicy = "drop",
        strip_image: Callable[[T], T | None] | None = None,
        on_idle: Callable[[], None] | None = None,
        idle_s: float = 0.2,
        name: str = "rerun-log",
    ) -> None:
        self._handle = handle
        self._on_idle = on_idle  # called when no item came for idle_s, and once before the thread ends
        self._idle_s = idle_s
        self._maxsize = maxsize
        self._policy = policy
        self._strip_image = strip_image
        self._queue: queue.Queue[object] = queue.Queue()  # bounded by hand, so non-droppable items always fit
        self._lock = threading.Lock()
        self.stats = WorkerStats()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, item: T, *, droppable: bool = True) -> bool:
        """Hand ``item`` to the worker. Returns False when it was dropped (never blocks under "drop")."""
        if self._closed:
            return False
        # counters change together with the hand-over, so an interrupt in between leaves them consistent
        depth = self._queue.qsize()
        stripped = False
        if droppable:
            if self._policy == "block":
                while self._queue.qsize() >= self._maxsize and self._thread.is_alive():
                    time.sleep(0.001)
            elif depth >= self._maxsize:
                with self._lock:
                    self.stats.submitted += 1
                    self.stats.items_dropped += 1
                return False
            elif depth >= self._maxsize // 2 and self._strip_image is not None:
                lighter = self._strip_image(item)
                if lighter is not None:
                    item, stripped = lighter, True
        with self._lock:
            self._queue.put(item)
            self.stats.submitted += 1
            self.stats.images_dropped += stripped
            self.stats.max_depth = max(self.stats.max_depth, depth + 1)
        return True

    def _call(self, fn: Callable[[], None]) -> None:
        try:
            fn()
        except Exception as exc:  # a logging failure must never take the pipeline down
            with self._lock:
                self.stats.errors += 1
                first = self.stats.last_error is None
                self.stats.last_error = f"{type(exc).__name__}: {exc}"
            if first:
                _log.warning("rerun logging failed: %s", exc)

    def _run(self) -> None:
        while True:
            if self._on_idle is None:
                item = self._queue.get()
            else:
                try:
                    item = self._queue.get(timeout=self._idle_s)
                except queue.Empty:
                    self._call(self._on_idle)
                    continue
            if item is _STOP:
                if self._on_idle is not None:
                    self._call(self._on_idle)
                return
            t0 = time.perf_counter()
            try:
                self._handle(item)  # type: ignore[arg-type]
            except Exception as exc:  # a logging failure must never take the pipeline down
                with self._lock:
                    self.stats.errors += 1
                    first = self.stats.last_error is None
                    self.stats.last_error = f"{type(exc).__name__}: {exc}"
                if first:
                    _log.warning("rerun logging failed: %s", exc)
            finally:
                with self._lock:
                    self.stats.handled += 1
                    self.stats.busy_s += time.perf_counter() - t0

    def close(self, timeout_s: float | None = None) -> None:
        """Stop accepting items, write out everything accepted, stop the thread."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(_STOP)
        self._thread.join(timeout_s)
