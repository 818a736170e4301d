"""Event matching and the annotated span, on hand-computed cases."""

from __future__ import annotations

import pytest

from dms.eval.match import Interval, Span, f1_score, match_events, maximum_matching, ratio


def iv(a: int, b: int, kind: str = "blink") -> Interval:
    return Interval(a, b, kind)


def count(detected: list[tuple[int, int]], labelled: list[tuple[int, int]], slack: int = 3) -> int:
    return len(maximum_matching([iv(*d) for d in detected], [iv(*lab) for lab in labelled], slack))


def test_slack_and_one_to_one() -> None:
    assert count([(10, 12)], [(15, 18)]) == 1  # gap of 3 frames: within slack
    assert count([(10, 11)], [(15, 18)]) == 0  # gap of 4 frames
    assert count([(10, 11)], [(15, 18)], slack=4) == 1
    assert count([(10, 12)], [(13, 18)], slack=0) == 0  # adjacent, not overlapping
    assert count([(10, 13)], [(13, 18)], slack=0) == 1  # one shared frame
    assert count([(10, 12), (13, 14)], [(10, 14)]) == 1  # two detections, one blink
    assert count([(10, 20)], [(10, 12), (15, 18)]) == 1  # one detection covering two blinks
    assert count([(10, 14), (16, 18)], [(12, 16), (17, 19)]) == 2
    # a maximum matching, not greedy by overlap: greedy would pair (10, 20) with (10, 20) and stop at 1
    assert count([(10, 20), (5, 8)], [(10, 20), (21, 23)]) == 2
    assert count([], [(1, 2)]) == 0 and count([(1, 2)], []) == 0


def test_pairs_prefer_overlap_among_equal_matchings() -> None:
    # one detection, two candidate labels: the one it overlaps more
    assert maximum_matching([iv(10, 14)], [iv(6, 10), iv(12, 16)], 3) == [(1, 0)]
    assert maximum_matching([iv(10, 14)], [iv(8, 13), iv(14, 20)], 3) == [(0, 0)]


def test_span_excludes_onsets_outside() -> None:
    labelled = [iv(20, 25), iv(60, 66)]
    detected = [iv(2, 6), iv(9, 14), iv(21, 24), iv(61, 65), iv(80, 85), iv(95, 99)]
    span = Span(10, 90)
    r = match_events(detected, labelled, span, 3)
    # (2, 6) and (9, 14) start before frame 10, (95, 99) after 90: not scored; (80, 85) is a false positive
    assert r.excluded_detected == (0, 1, 5)
    assert r.pairs == ((0, 2), (1, 3))
    assert r.unmatched_detected == (4,)
    assert r.unmatched_labelled == ()
    # without a span all six are scored
    r2 = match_events(detected, labelled, None, 3)
    assert r2.excluded_detected == () and r2.unmatched_detected == (0, 1, 4, 5)


def test_detection_starting_before_span_does_not_match_a_label_inside() -> None:
    """Onset rule: a detection with its onset one frame before the span is excluded even if it overlaps a label."""
    r = match_events([iv(9, 15)], [iv(10, 14)], Span(10, 50), 3)
    assert r.excluded_detected == (0,) and r.unmatched_labelled == (0,) and r.pairs == ()
    r = match_events([iv(10, 15)], [iv(10, 14)], Span(10, 50), 3)
    assert r.pairs == ((0, 0),)


def test_negative_slack_rejected() -> None:
    with pytest.raises(ValueError, match="slack_frames"):
        match_events([], [], None, -1)


def test_ratio_and_f1() -> None:
    assert ratio(0, 0) == 1.0 and ratio(3, 4) == 0.75
    assert f1_score(0.8, 1.0) == pytest.approx(2 * 0.8 / 1.8)
    assert f1_score(0.0, 0.0) == 0.0
