"""dms.state.events: an open episode becomes a completed event."""

from __future__ import annotations

from dms.state.events import DriverEvent, Episode


def test_episode_event() -> None:
    ep = Episode(onset_s=1.5, onset_frame=45, last_s=2.0, last_frame=60, peak=0.9)
    assert ep.event("blink", 2.25) == DriverEvent("blink", 1.5, 2.25, 0.75, 45, 60, 0.9)
