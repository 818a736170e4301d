"""A one-line live status on a terminal (``hmvfas vision``, ``dms --live``, ``control``); silent otherwise.

The line is redrawn in place (``\\r`` ... erase to end of line) at most every ``min_interval_s``, only when the
stream is a TTY (a log file or a pipe never sees it). Log records written to the same stream first erase the
line (a :class:`logging.Filter` on the handlers that write there), so a warning never lands in the middle of
it; the next redraw puts it back. ``close`` erases it.
"""

from __future__ import annotations

import logging
import sys
import time
from collections import deque
from collections.abc import Callable
from typing import TextIO


class StatusLine:
    """``due()`` says whether a redraw would happen now (cheap: compute the text only then); ``show(text)``."""

    def __init__(
        self,
        prefix: str,
        *,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        min_interval_s: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = enabled if enabled is not None else bool(isatty is not None and isatty())
        self.prefix = prefix
        self.min_interval_s = min_interval_s
        self._clock = clock
        self._last_draw = -1e18
        self._drawn = False
        self._filter: _EraseFirst | None = None
        self._handlers: list[logging.Handler] = []

    def due(self) -> bool:
        return self.enabled and self._clock() - self._last_draw >= self.min_interval_s

    def show(self, text: str) -> None:
        """Draw ``prefix + text`` in place (when enabled; call after :meth:`due` to keep the rate)."""
        if not self.enabled:
            return
        self.stream.write(f"\r{self.prefix}{text}\x1b[K")
        self.stream.flush()
        self._last_draw = self._clock()
        self._drawn = True

    def erase(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def attach_logging(self, logger: logging.Logger | None = None) -> None:
        """Erase the line before each record that a handler of ``logger`` (default: root) writes to this stream."""
        if not self.enabled:
            return
        self._filter = _EraseFirst(self)
        for h in (logger or logging.getLogger()).handlers:
            if getattr(h, "stream", None) is self.stream:
                h.addFilter(self._filter)
                self._handlers.append(h)

    def close(self) -> None:
        self.erase()
        if self._filter is not None:
            for h in self._handlers:
                h.removeFilter(self._filter)
        self._handlers.clear()

    def __enter__(self) -> StatusLine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _EraseFirst(logging.Filter):
    def __init__(self, line: StatusLine) -> None:
        super().__init__()
        self.line = line

    def filter(self, record: logging.LogRecord) -> bool:
        self.line.erase()
        return True


def fmt_seconds(value: float | None, digits: int = 2) -> str:
    """``1.23 s`` or ``-`` for unknown."""
    return "-" if value is None else f"{value:.{digits}f} s"


class RateMeter:
    """Events per second over a sliding window (for the fps in a status line)."""

    def __init__(self, window_s: float = 2.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.window_s = window_s
        self._clock = clock
        self._times: deque[float] = deque()

    def tick(self) -> None:
        now = self._clock()
        self._times.append(now)
        cut = now - self.window_s
        while self._times and self._times[0] < cut:
            self._times.popleft()

    def rate(self) -> float | None:
        if len(self._times) < 2:
            return None
        span = self._times[-1] - self._times[0]
        return (len(self._times) - 1) / span if span > 0 else None
