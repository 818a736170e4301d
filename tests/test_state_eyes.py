"""dms.state.eyes: closure, blinks and long closures, PERCLOS, blink rate, the adapted closed level."""

from __future__ import annotations

import math

import pytest

from dms.features import FrameFeatures
from dms.state.config import TemporalConfig
from dms.state.events import DriverEvent
from dms.state.eyes import EyeDetector, efv_ratio

FPS = 30.0


def feat(efv: float) -> FrameFeatures:
    return FrameFeatures(efv, efv, efv, 0.05, 1.5, 0.0, 0.0, 0.0, 80.0, 0.9)


def run(eyes: EyeDetector, efv_of_t: list[tuple[float, float]], seconds: float) -> list[DriverEvent]:
    """Feed efv(t) (piecewise: (start_s, efv) steps) at 30 fps; the events."""
    out: list[DriverEvent] = []
    for i in range(int(seconds * FPS)):
        t = i / FPS
        efv = [v for start, v in efv_of_t if t >= start - 1e-9][-1]
        eyes.step(t, feat(efv), i, None if i == 0 else 1 / FPS, out)
    return out


def test_ratio_and_closure() -> None:
    assert efv_ratio(0.15, 0.3) == 0.5 and math.isnan(efv_ratio(0.1, 0.0)) and math.isnan(efv_ratio(math.nan, 1))
    eyes = EyeDetector(TemporalConfig(closed_eye_ratio=0.45), open_level=0.3)
    assert eyes.closure_of(1.0) == 0.0 and eyes.closure_of(0.45) == pytest.approx(1.0)
    assert eyes.closure_of(0.725) == pytest.approx(0.5) and eyes.mostly_closed_ratio() == pytest.approx(0.725)
    assert eyes.closure_of(0.1) == 1.0 and math.isnan(eyes.closure_of(math.nan))


def test_blink_then_long_closure_and_perclos() -> None:
    eyes = EyeDetector(TemporalConfig(closed_eye_ratio=0.45, closed_level_events=0), open_level=0.3)
    # shut 0.2 s at 1 s (a blink), shut 1.0 s at 3 s (a long closure), open again until 10 s
    events = run(eyes, [(0.0, 0.3), (1.0, 0.1), (1.2, 0.3), (3.0, 0.1), (4.0, 0.3)], 10.0)
    assert [e.kind for e in events] == ["blink", "long_closure"]
    blink, long = events
    assert (blink.onset_frame, blink.last_frame, blink.onset_s) == (30, 35, 1.0)
    assert blink.duration_s == pytest.approx(0.2) and blink.peak == 1.0
    assert long.duration_s == pytest.approx(1.0) and long.onset_s == pytest.approx(3.0)
    perclos, covered = eyes.perclos()
    assert covered == pytest.approx(299 / FPS) and perclos == pytest.approx(1.2 / (299 / FPS), abs=1e-9)
    assert list(eyes.blinks) == [1.0] and list(eyes.long_closures) == [pytest.approx(3.0)]
    assert eyes.blink_rate_per_min(10.0) == pytest.approx(6.0)  # one blink in 10 s
    assert eyes.blink_rate_per_min(0.5) == 0.0  # under a second observed: no rate yet


def test_closed_level_follows_the_deepest_points_and_noise_is_ignored() -> None:
    eyes = EyeDetector(TemporalConfig(closed_eye_ratio=0.45, closed_level_events=2), open_level=0.3)
    events = run(eyes, [(0.0, 0.3), (1.0, 0.18), (1.2, 0.3), (2.0, 0.12), (2.2, 0.3), (3.0, 0.1), (3.02, 0.3)], 4)
    assert len(events) == 2  # the single-frame dip at 3 s is shorter than min_blink_s
    assert eyes.closed_ratio == pytest.approx((0.6 + 0.4) / 2)  # median of the two deepest EFV / level


def test_open_level_tracks_slow_drift_only_while_open() -> None:
    eyes = EyeDetector(TemporalConfig(closed_eye_ratio=0.45, adapt_tau_s=1.0, adapt_band=0.25), open_level=0.3)
    out: list[DriverEvent] = []
    eyes.step(0.0, feat(0.33), 0, None, out)  # no dt: no adaptation
    assert eyes.open_level == 0.3
    eyes.step(0.1, feat(0.33), 1, 0.1, out)
    assert eyes.open_level == pytest.approx(0.3 + 0.03 * 0.1)
    eyes.step(0.2, feat(0.5), 2, 0.1, out)  # outside the band: ignored
    assert eyes.open_level == pytest.approx(0.303)
    eyes.invalidate()
    assert math.isnan(eyes.closure)
