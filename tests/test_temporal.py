"""Temporal stage on synthetic feature sequences whose events are known by construction."""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from dms.errors import DmsError
from dms.features import FrameFeatures
from dms.state.temporal import DriverEvent, DriverMonitor, TemporalConfig, TemporalState, count_reversals

OPEN = 0.30  # open-eye EFV of the synthetic driver
SHUT = 0.10  # EFV with the eyes shut (closure = 1 with the default closed_eye_ratio 0.45)


def feat(efv: float = OPEN, mfv: float = 0.05, yaw: float = 0.0, pitch: float = 0.0) -> FrameFeatures:
    return FrameFeatures(efv, efv, efv, mfv, 2.0, yaw, pitch, 0.0, 80.0, 0.95)


Signal = Callable[[float], FrameFeatures | None]


# The hand-computed closure fractions of these tests take a shut eye at 0.45 x the open level before any closure
# is seen (the default before the attention mesh; the mechanism under test does not depend on the value).
BASE = TemporalConfig(closed_eye_ratio=0.45)


def run(
    signal: Signal, duration_s: float, fps: float = 30.0, cfg: TemporalConfig | None = None
) -> tuple[DriverMonitor, list[TemporalState], list[DriverEvent]]:
    m = DriverMonitor(cfg or BASE)
    states: list[TemporalState] = []
    events: list[DriverEvent] = []
    n = int(round(duration_s * fps))
    for i in range(n):
        t = i / fps
        s = m.update(t, signal(t))
        states.append(s)
        events.extend(s.new_events)
    events.extend(m.finish(n / fps))
    return m, states, events


def closed_between(*spans: tuple[float, float]) -> Signal:
    def f(t: float) -> FrameFeatures:
        return feat(SHUT if any(a <= t < b for a, b in spans) else OPEN)

    return f


def kinds(events: list[DriverEvent], kind: str) -> list[DriverEvent]:
    return [e for e in events if e.kind == kind]


# ---------------------------------------------------------------- calibration


@pytest.mark.parametrize("fps", [10.0, 30.0, 60.0])
def test_calibration_takes_two_seconds_of_valid_frames_at_any_rate(fps: float) -> None:
    _, states, _ = run(lambda t: feat(), 3.0, fps)
    done = next(s.timestamp_s for s in states if s.calibrated)
    assert done == pytest.approx(2.0, abs=1.5 / fps)
    assert states[0].calibration_progress == 0.0
    prog = [s.calibration_progress for s in states if not s.calibrated]
    assert prog == sorted(prog) and 0.4 < prog[len(prog) // 2] < 0.6  # grows with time, reported throughout
    assert all(s.open_eye_level == pytest.approx(OPEN) for s in states)  # reported while calibrating too


def test_calibration_counts_only_valid_time() -> None:
    # face missing from 0.5 s to 2.5 s: the frames before it give 14 intervals (0.467 s), the gap counts
    # nothing, so the 2 s are complete at 2.5 + (2 - 0.467) = 4.033 s
    _, states, _ = run(lambda t: None if 0.5 <= t < 2.5 else feat(), 4.5)
    done = next(s.timestamp_s for s in states if s.calibrated)
    assert done == pytest.approx(2.5 + 2.0 - 14 / 30, abs=1 / 30 + 1e-9)


def test_calibration_robust_to_closures_in_it() -> None:
    # 45 % of the calibration period with the eyes shut (two long closures): level stays the open level
    _, states, events = run(closed_between((0.1, 0.6), (1.0, 1.4)), 4.0)
    assert states[-1].open_eye_level == pytest.approx(OPEN, rel=1e-3)
    # and the closures inside the calibration period are reported once it completes
    lc = kinds(events, "long_closure")
    assert [round(e.onset_s, 2) for e in lc] == [0.1]
    assert lc[0].duration_s == pytest.approx(0.5, abs=1 / 30 + 1e-9)
    assert len(kinds(events, "blink")) == 1  # 1.0-1.4 s: 0.4 s < 0.5 s


def test_short_clip_calibrates_at_finish() -> None:
    _, _, events = run(closed_between((0.5, 0.7)), 1.2)
    assert len(kinds(events, "blink")) == 1


def test_adaptive_level_follows_slow_drift_not_closures() -> None:
    def f(t: float) -> FrameFeatures:
        level = OPEN if t < 10 else OPEN * (1.0 - 0.2 * min(1.0, (t - 10) / 200))
        closed = (t % 7.0) < 0.2  # a 0.2 s blink every 7 s
        return feat(SHUT if closed else level)

    _, states, events = run(f, 400.0, 15.0)
    assert states[-1].open_eye_level == pytest.approx(0.8 * OPEN, rel=0.03)
    assert len(kinds(events, "blink")) == pytest.approx(400 / 7, abs=2)


# ---------------------------------------------------------------- blinks and long closures


@pytest.mark.parametrize("fps", [15.0, 30.0, 90.0])
def test_blink_and_long_closure_timing_independent_of_frame_rate(fps: float) -> None:
    _, states, events = run(closed_between((3.0, 3.2), (5.0, 5.8)), 8.0, fps)
    (blink,) = kinds(events, "blink")
    (long,) = kinds(events, "long_closure")
    tol = 1.0 / fps + 1e-9
    assert blink.onset_s == pytest.approx(3.0, abs=tol) and blink.duration_s == pytest.approx(0.2, abs=tol)
    assert long.onset_s == pytest.approx(5.0, abs=tol) and long.duration_s == pytest.approx(0.8, abs=tol)
    assert long.offset_s - long.onset_s == pytest.approx(long.duration_s)
    at = {round(s.timestamp_s * fps): s for s in states}
    s = at[round(3.1 * fps)]
    assert s.eye_closed and s.blink_active and not s.long_closure_active and s.eye_closure == 1.0
    s = at[round(5.7 * fps)]
    assert s.long_closure_active and not s.blink_active and s.eye_closed_s == pytest.approx(0.7, abs=tol)
    assert at[round(4.0 * fps)].eye_closure == 0.0


def test_eye_closure_fraction_and_hysteresis() -> None:
    cfg = BASE

    # EFV / level <= 0.80 closes, > 0.88 reopens; closure = (1 - r) / (1 - 0.45) before any closure is seen
    def f(t: float) -> FrameFeatures:
        if 3.0 <= t < 3.15:
            return feat(OPEN * 0.65)  # closes
        if 3.15 <= t < 3.4:
            return feat(OPEN * 0.80)  # between the thresholds: stays closed
        return feat(OPEN)

    _, states, events = run(f, 5.0, 30.0, cfg)
    (blink,) = kinds(events, "blink")
    assert blink.duration_s == pytest.approx(0.4, abs=1 / 30 + 1e-9)
    s = next(s for s in states if abs(s.timestamp_s - 3.1) < 0.01)
    assert s.eye_closure == pytest.approx((1 - 0.65) / 0.55)


def test_closed_level_adapts_to_shallow_closures() -> None:
    """Landmarks that close only to 0.72 x the open level (a plain mesh): after a few closures the closed
    level follows, so the bottom of a blink reads as fully closed and PERCLOS P80 counts it."""
    shallow = OPEN * 0.72

    def f(t: float) -> FrameFeatures:
        return feat(shallow if t > 2.5 and (t % 3.0) < 0.3 else OPEN)

    m, states, events = run(f, 20.0)
    assert len(kinds(events, "blink")) == 6
    assert m.closed_ratio == pytest.approx(0.72)  # the median deepest point of the closures
    s = next(s for s in states if abs(s.timestamp_s - 18.1) < 0.01)
    assert s.eye_closed and s.eye_closure == 1.0
    assert states[-1].perclos == pytest.approx(6 * 0.3 / 20.0, abs=0.02)
    fixed, states, _ = run(f, 20.0, cfg=TemporalConfig(closed_eye_ratio=0.45, closed_level_events=0))
    assert fixed.closed_ratio == 0.45 and states[-1].perclos == 0.0


def test_slow_reopening_is_not_a_long_closure() -> None:
    """A blink whose lids come back slowly (mostly open again after 0.2 s, fully after 0.8 s) is a blink:
    a long closure needs the eye mostly closed (closure >= 0.5) for 0.5 s."""

    def f(t: float) -> FrameFeatures:
        if 3.0 <= t < 3.2:
            return feat(SHUT)
        if 3.2 <= t < 3.8:
            return feat(OPEN * 0.8)  # below reopen_ratio 0.88, above the halfway point
        return feat(OPEN)

    _, _, events = run(f, 5.0)
    (blink,) = events
    assert blink.kind == "blink" and blink.duration_s == pytest.approx(0.8, abs=1 / 30 + 1e-9)


def test_noise_and_single_frame_dips_are_not_blinks() -> None:
    _, _, events = run(
        lambda t: feat(SHUT if abs(t - 3.0) < 0.01 else OPEN * (1 + 0.05 * math.sin(7 * t))), 5.0
    )
    assert events == []


def test_face_loss_ends_a_closure() -> None:
    _, _, events = run(lambda t: None if 3.2 <= t < 4.0 else feat(SHUT if 3.0 <= t < 3.2 else OPEN), 5.0)
    (blink,) = events
    assert blink.duration_s == pytest.approx(0.2, abs=1 / 30 + 1e-9)


# ---------------------------------------------------------------- PERCLOS and blink rate


def test_perclos_time_weighted_and_windowed() -> None:
    cfg = TemporalConfig(perclos_window_s=10.0)
    # after calibration: closed 1 s in every 5 s (20 %)
    _, states, _ = run(lambda t: feat(SHUT if t > 2 and (t % 5.0) >= 4.0 else OPEN), 22.0, 30.0, cfg)
    assert states[-1].perclos == pytest.approx(0.2, abs=0.01)
    assert states[-1].perclos_covered_s == pytest.approx(10.0, abs=0.05)
    # with the eyes open for a whole window PERCLOS returns to 0
    _, states, _ = run(lambda t: feat(SHUT if 3 <= t < 5 else OPEN), 16.0, 30.0, cfg)
    assert states[-1].perclos == 0.0
    s = next(s for s in states if abs(s.timestamp_s - 5.0) < 0.01)
    assert s.perclos == pytest.approx(2.0 / 5.0, abs=0.02)  # 2 s closed of 5 s (calibration replayed)
    # half-closed eyes (closure < 0.8) do not count for P80
    _, states, _ = run(lambda t: feat(OPEN * 0.6), 6.0, 30.0, cfg)
    assert states[-1].perclos == 0.0


def test_blink_rate_per_minute() -> None:
    # a 0.15 s blink every 4 s from t = 3 s: 15 per minute
    _, states, events = run(lambda t: feat(SHUT if t > 3 and (t % 4.0) < 0.15 else OPEN), 123.0, 30.0)
    assert len(kinds(events, "blink")) == 30
    assert states[-1].blink_rate_per_min == pytest.approx(15.0, abs=0.5)


# ---------------------------------------------------------------- yawns and talking


def test_yawn_needs_one_second_of_wide_opening() -> None:
    def f(t: float) -> FrameFeatures:
        wide = 3.0 <= t < 4.5 or 6.0 <= t < 6.6
        return feat(mfv=0.7 if wide else 0.05)

    _, states, events = run(f, 8.0)
    (yawn,) = kinds(events, "yawn")
    assert yawn.onset_s == pytest.approx(3.0, abs=1 / 30 + 1e-9)
    assert yawn.duration_s == pytest.approx(1.5, abs=1 / 30 + 1e-9)
    assert yawn.peak == pytest.approx(0.7)
    at = {round(s.timestamp_s * 30): s for s in states}
    assert not at[round(3.5 * 30)].yawn_active and at[round(4.2 * 30)].yawn_active
    assert at[round(4.2 * 30)].yawns_in_window == 1 and states[-1].yawns_in_window == 1


def test_yawn_survives_short_dips() -> None:
    # 0.55 with a 0.1 s dip to 0.48 (below yawn_mfv 0.5, a wobble smaller than talk_mfv_swing)
    _, _, events = run(
        lambda t: feat(mfv=(0.48 if 3.6 <= t < 3.7 else 0.55) if 3.0 <= t < 4.5 else 0.05), 6.0
    )
    assert len(kinds(events, "yawn")) == 1


def test_talking_is_not_a_yawn() -> None:
    # speech: the mouth opens and closes at ~4 Hz, with wide openings, for 4 s
    def f(t: float) -> FrameFeatures:
        if 3.0 <= t < 7.0:
            return feat(mfv=0.35 + 0.3 * math.sin(2 * math.pi * 4.0 * t))
        return feat(mfv=0.05)

    _, states, events = run(f, 8.0)
    assert kinds(events, "yawn") == []
    assert sum(s.talking for s in states if 4 < s.timestamp_s < 7) > 0.9 * 3 * 30
    assert not states[-1].talking


def test_count_reversals() -> None:
    assert count_reversals([0, 1, 0, 1, 0], 0.5) == 3
    assert count_reversals([0, 0.1, 0, 0.1], 0.5) == 0
    assert count_reversals([0, 1, 2, 3], 0.5) == 0
    assert count_reversals([], 0.5) == 0


# ---------------------------------------------------------------- looking away


def test_looking_away_episode() -> None:
    _, states, events = run(lambda t: feat(yaw=45.0 if 3.0 <= t < 5.0 else 2.0), 6.0)
    (away,) = kinds(events, "look_away")
    assert away.onset_s == pytest.approx(3.0, abs=1 / 30 + 1e-9)
    assert away.duration_s == pytest.approx(2.0, abs=1 / 30 + 1e-9)
    assert away.peak == pytest.approx(43.0)  # deviation from the neutral head yaw, 2 deg (every on-road sample)
    s = next(s for s in states if abs(s.timestamp_s - 4.5) < 0.01)
    assert s.looking_away and s.looking_away_s == pytest.approx(1.5, abs=0.04)
    assert s.yaw_dev_deg == pytest.approx(43.0)
    _, _, events = run(lambda t: feat(pitch=-30.0 if 3.0 <= t < 3.3 else 0.0), 6.0)
    assert events == []  # a 0.3 s glance is no event


# ---------------------------------------------------------------- finish, bad input, config


def test_finish_closes_open_events() -> None:
    m = DriverMonitor(BASE)
    for i in range(150):
        t = i / 30
        m.update(t, feat(SHUT if t >= 4.0 else OPEN, mfv=0.7 if t >= 3.5 else 0.05))
    ev = m.finish(5.0)
    assert sorted(e.kind for e in ev) == ["long_closure", "yawn"]
    assert m.finish(5.0) == []


def test_bad_timestamps_and_invalid_features() -> None:
    m = DriverMonitor(BASE)
    with pytest.raises(DmsError):
        m.update(math.nan, feat())
    m.update(1.0, feat())
    s = m.update(0.5, feat())  # going backwards: ignored
    assert s.timestamp_s == 1.0 and s.new_events == []
    s = m.update(1.1, feat(efv=math.nan))
    assert not s.features_valid and math.isnan(s.eye_closure)
    s = m.update(1.2, None)
    assert not s.face_present


@pytest.mark.parametrize(
    "kwargs",
    [
        {"calibration_s": 0.0},
        {"closed_eye_ratio": 1.0},
        {"close_ratio": 0.9, "reopen_ratio": 0.85},
        {"closed_eye_ratio": 0.85},
        {"closed_level_events": 2.5},
        {"perclos_window_s": -1.0},
        {"yawn_mfv": math.inf},
    ],
)
def test_config_validation(kwargs: dict[str, float]) -> None:
    with pytest.raises(DmsError):
        TemporalConfig(**kwargs)  # type: ignore[arg-type]


def test_event_frames_and_times_name_the_same_instants() -> None:
    """A blink shut over frames 90..95 at 30 fps: onset_frame/onset_s are frame 90, last_frame is frame 95 (the
    last one inside), offset_s is frame 96's time (when it ended), and events.json says exactly that."""
    import json

    from dms.outputs import _jsonable

    _, _, events = run(closed_between((3.0, 3.19)), 5.0)
    (blink,) = kinds(events, "blink")
    assert (blink.onset_frame, blink.last_frame) == (90, 95)
    assert blink.onset_s == pytest.approx(90 / 30) and blink.offset_s == pytest.approx(96 / 30)
    assert blink.duration_s == pytest.approx(blink.offset_s - blink.onset_s)
    row = json.loads(json.dumps(_jsonable(blink)))
    assert set(row) == {"kind", "onset_s", "offset_s", "duration_s", "onset_frame", "last_frame", "peak"}


def test_config_from_a_toml_table() -> None:
    from dms.config import load_config

    cfg = load_config(overrides={"temporal": {"perclos_window_s": 30}})
    assert cfg.temporal.perclos_window_s == 30.0 and isinstance(cfg.temporal.perclos_window_s, float)
    with pytest.raises(DmsError, match="unknown key temporal.perclos_window "):
        load_config(overrides={"temporal": {"perclos_window": 30}})
    with pytest.raises(DmsError, match="temporal.closed_level_events must be an integer"):
        load_config(overrides=["temporal.closed_level_events=2.5"])
