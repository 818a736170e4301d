"""A one-line progress bar (frames, percent, fps, ETA) on a terminal; silent when the stream is not a TTY."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


def format_eta(seconds: float | None) -> str:
    """``H:MM:SS`` (or ``M:SS`` under an hour); ``?`` when unknown."""
    if seconds is None or seconds != seconds or seconds < 0 or seconds > 1e7:
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, sec = divmod(rem, 60)
    return f"{h}:{m:02d}:{sec:02d}" if h else f"{m}:{sec:02d}"


def render(name: str, done: int, total: int | None, fps: float | None, width: int = 24) -> str:
    """The bar text for ``done`` of ``total`` frames at ``fps`` frames per wall second."""
    rate = f"{fps:5.1f} fps" if fps else "  ... fps"
    if total and total > 0:
        frac = min(1.0, done / total)
        fill = int(round(frac * width))
        eta = format_eta((total - done) / fps if fps else None)
        return (
            f"{name} |{'#' * fill}{'.' * (width - fill)}| {done}/{total} {100 * frac:3.0f}% {rate} ETA {eta}"
        )
    return f"{name} {done} frames {rate}"


class Progress:
    """Redraws at most ``min_interval_s`` apart on ``stream`` when it is a TTY (or ``enabled=True``)."""

    def __init__(
        self,
        name: str,
        total: int | None,
        *,
        stream: TextIO | None = None,
        enabled: bool | None = None,
        min_interval_s: float = 0.2,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = stream if stream is not None else sys.stderr
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = enabled if enabled is not None else bool(isatty and isatty())
        self.name, self.total, self.min_interval_s, self._clock = name, total, min_interval_s, clock
        self.done = 0
        self._t0 = clock()
        self._last_draw = -1e18
        self._drawn = False

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = self._clock()
        if now - self._last_draw >= self.min_interval_s:
            self._draw(now)

    def _draw(self, now: float) -> None:
        elapsed = now - self._t0
        fps = self.done / elapsed if elapsed > 0 else None
        self.stream.write("\r" + render(self.name, self.done, self.total, fps) + "\x1b[K")
        self.stream.flush()
        self._last_draw = now
        self._drawn = True

    def close(self, *, finished: bool = False) -> None:
        """Final redraw and newline. ``finished``: the stream ended normally, so the frames seen are the total
        (a container's frame count can overstate the decodable frames, e.g. Indeo null frames)."""
        if finished and self.total is not None:
            self.total = self.done
        if self.enabled and self._drawn:
            self._draw(self._clock())
            self.stream.write("\n")
            self.stream.flush()
