"""The one-line live status of a live run (``hmvfas dms --live``, ``hmvfas vision``): a session hook.

Shown on stderr only when it is a terminal (:class:`control.infra.statusline.StatusLine`); reads
``frame N | 24.9 fps | R 1.23 s | state none`` plus whatever ``extra`` adds (the vision process: the
controller match and the Zenoh peers).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from control.infra.statusline import RateMeter, StatusLine, fmt_seconds

if TYPE_CHECKING:
    from dms.pipeline import PipelineItem
    from dms.records import FrameRecord
    from dms.state.temporal import DriverEvent


def status_text(record: FrameRecord, fps: float | None) -> str:
    """The status of the newest frame: index, frame rate, R (or why unknown), the driver's state."""
    rate = "... fps" if fps is None else f"{fps:.1f} fps"
    if record.reaction_time_s is not None:
        r = f"R {fmt_seconds(record.reaction_time_s)}"
    else:
        r = f"R unknown ({record.unknown_detail or record.unknown_reason or 'no estimate'})"
    state = record.warning_level or record.fatigue_level or "-"
    return f"frame {record.frame_index} | {rate} | {r} | state {state}"


class LiveStatus:
    """A :class:`dms.session.SessionHook` that keeps the status line up to date (at most twice a second)."""

    def __init__(self, line: StatusLine, extra: Callable[[], str] | None = None) -> None:
        self.line = line
        self.extra = extra
        self.meter = RateMeter()

    def on_item(self, item: PipelineItem) -> None:
        self.meter.tick()
        if self.line.due():
            tail = f" | {self.extra()}" if self.extra is not None else ""
            self.line.show(status_text(item.record, self.meter.rate()) + tail)

    def on_finish(self, events: list[DriverEvent]) -> None:
        self.line.close()
