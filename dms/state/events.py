"""Driver events: a completed :class:`DriverEvent` and the open :class:`Episode` a detector is tracking."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

EventKind = Literal["blink", "long_closure", "yawn", "look_away"]


@dataclass(frozen=True)
class DriverEvent:
    """A completed event over the frames ``onset_frame`` .. ``last_frame`` (both inside it).

    ``onset_s`` is the time of the first frame in it; ``offset_s`` the time it ended: that of the first frame
    after it (at the end of the stream, the last frame's time plus one frame period), so duration = offset -
    onset. (The last frame was called ``offset_frame`` before, which paired it with the wrong time.)
    """

    kind: EventKind
    onset_s: float
    offset_s: float
    duration_s: float
    onset_frame: int | None = None  # frame index of the first frame in the event
    last_frame: int | None = None  # frame index of the last frame in the event
    # max eye closure 0..1 (eyes), max MFV (yawn), max angle deviation (look_away, degrees)
    peak: float | None = None


@dataclass
class Episode:
    """An event in progress (mutable: the detector extends it frame by frame)."""

    onset_s: float
    onset_frame: int | None
    last_s: float  # time of the last sample inside the episode
    last_frame: int | None
    peak: float
    extra: dict[str, float] = field(default_factory=dict)
    samples: list[tuple[float, float]] = field(default_factory=list)  # (t, EFV / open level), eyes only

    def event(self, kind: EventKind, offset_s: float) -> DriverEvent:
        """The completed event, ending at ``offset_s``."""
        return DriverEvent(
            kind, self.onset_s, offset_s, offset_s - self.onset_s, self.onset_frame, self.last_frame, self.peak
        )
