"""Blink evaluation without the face networks: tag -> video mapping and span, CSV labels on the frame grid,
frame rebuilding, the whole chain with scripted landmarks, and the reports."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.eval.blinks import (
    ClipLabels,
    ClipScore,
    LabelSpec,
    find_clips,
    labels_from_csv,
    labels_from_tag,
    overall,
    read_tag,
    rebuilt_frames,
    score_clip,
    tag_to_video_frame,
    trace_clip,
)
from dms.eval.match import Interval, Span, match_events
from dms.eval.report import report_json, report_text, worst_clips
from dms.labels import LabelInterval, TagAnnotation
from models.types import FrameResult
from tests.data_paths import SHARED_DATA
from tests.test_eval_fakes import FakeFace, scripted_landmarks, write_video

DATA = SHARED_DATA
VIDEOS = DATA / "videos"


def _need_data() -> None:
    if not VIDEOS.is_dir():
        pytest.skip(f"labelled clips not found: {VIDEOS}")


# Labelled blinks as listed in shared/data/SOURCES.md (tag frame numbers).
@pytest.mark.parametrize(
    ("clip", "frames", "blinks"),
    [
        ("000003M_FNN", 142, [(24, 30), (79, 85), (133, 139)]),
        ("000003M_UNN", 140, [(26, 31), (56, 62), (88, 95), (97, 101), (128, 134)]),
        ("000009M_FTN", 132, [(3, 23), (35, 45), (61, 80), (101, 114)]),
    ],
)
def test_read_real_tag_files(clip: str, frames: int, blinks: list[tuple[int, int]]) -> None:
    _need_data()
    tag = read_tag(VIDEOS / f"{clip}.tag")
    assert tag.frames == frames and (tag.first_id, tag.last_id, tag.id_base) == (1, frames, 1)
    assert list(tag.blinks) == blinks


def test_tag_to_video_frame() -> None:
    # round((N - 1) V / T) with V = 149, T = 142
    assert tag_to_video_frame(1, 149, 142) == 0
    assert tag_to_video_frame(24, 149, 142) == round(23 * 149 / 142) == 24
    assert tag_to_video_frame(139, 149, 142) == round(138 * 149 / 142) == 145
    # IDs from 0: round(N V / T)
    assert tag_to_video_frame(0, 100, 50, id_base=0) == 0
    assert tag_to_video_frame(7, 100, 50, id_base=0) == 14


def _tag(first: int, last: int, rows: int, blinks: tuple[tuple[int, int], ...], base: int = 1) -> TagAnnotation:
    return TagAnnotation("t.tag", rows, first, last, base, blinks)


def test_labels_from_tag_late_start_ids_vs_rows() -> None:
    """IDs 11..100 (90 rows) of a 150-frame video: ids -> T = 100, frame N -> round((N - 1) * 1.5)."""
    tag = _tag(11, 100, 90, ((21, 25), (91, 100)))
    ids = labels_from_tag(tag, 150, "ids")
    assert [(i.onset_frame, i.last_frame) for i in ids.intervals] == [(30, 36), (135, 148)]
    assert ids.span == Span(15, 148)
    rows = labels_from_tag(tag, 150, "rows")  # T = 90: round((N - 1) * 150 / 90), clipped to frame 149
    assert [(i.onset_frame, i.last_frame) for i in rows.intervals] == [(33, 40), (149, 149)]
    assert rows.span == Span(17, 149)
    assert "T = 100 (ids)" in ids.detail and "T = 90 (rows)" in rows.detail


def test_labels_from_tag_zero_based() -> None:
    ids = labels_from_tag(_tag(0, 49, 50, ((10, 12),), base=0), 100, "ids")
    assert ids.intervals == (Interval(20, 24, "blink"),) and ids.span == Span(0, 98)


def test_labels_from_tag_wrong_video() -> None:
    with pytest.raises(DmsError, match="the tag annotates 1000 frames but the video has 60"):
        labels_from_tag(_tag(1, 1000, 1000, ()), 60, "ids")


def test_labels_from_csv_on_the_frame_grid() -> None:
    rows = (
        LabelInterval(1.0, 1.2, "yawn"),
        LabelInterval(0.5, 0.6, None),
        LabelInterval(2.0, 2.5, "blink"),
        LabelInterval(3.9, 9.0, None),
    )
    lab = labels_from_csv(rows, "l.csv", 30.0, 120, ("yawn",))
    # rows without a kind count as yawn; the blink row is left out; 9.0 s is clipped to the last frame (119)
    assert lab.intervals == (Interval(15, 18, "yawn"), Interval(30, 36, "yawn"), Interval(117, 119, "yawn"))
    assert lab.span == Span(0, 119)
    with pytest.raises(DmsError, match="starts after the video"):
        labels_from_csv((LabelInterval(4.0, 4.5, None),), "l.csv", 30.0, 120, ("yawn",))


def test_find_clips_recursive(tmp_path: Path) -> None:
    (tmp_path / "s" / "t").mkdir(parents=True)
    for rel in ("a.avi", "a.tag", "s/b.mp4", "s/b.tag", "s/t/c.mpg", "s/no_tag.avi", "s/t/c.tag", "d.tag", "e.avi"):
        (tmp_path / rel).write_bytes(b"")
    (tmp_path / "e.csv").write_text("1,2\n")
    assert [p.name for p in find_clips(tmp_path)] == ["a.avi", "b.mp4", "c.mpg"]
    assert [p.name for p in find_clips(tmp_path, ".csv")] == ["e.avi"]
    with pytest.raises(DmsError):
        find_clips(tmp_path / "nope")


def test_rebuilt_frames_fill_indeo_null_frames() -> None:
    _need_data()
    path = VIDEOS / "000003M_FNN.avi"
    cap = cv2.VideoCapture(str(path))
    fps = cap.get(cv2.CAP_PROP_FPS)
    stamps = []
    while True:
        ok, _ = cap.read()
        if not ok:
            break
        stamps.append(cap.get(cv2.CAP_PROP_POS_MSEC))
    cap.release()
    frames = list(rebuilt_frames(path))
    assert [i for i, _, _ in frames] == list(range(len(frames)))  # contiguous
    assert len(frames) == round(stamps[-1] * fps / 1000) + 1  # V from the last timestamp
    assert sum(fresh for _, _, fresh in frames) == len(stamps)  # every decoded frame used once
    assert len(frames) == 149 and len(stamps) < 149  # the header's 149 frames, fewer decoded
    k = next(i for i, _, fresh in frames if not fresh)
    assert np.array_equal(frames[k][1], frames[k - 1][1])  # a repeated frame is the previous image


def test_score_clip_with_scripted_landmarks() -> None:
    """The whole chain on a real clip with a fake face stage that closes the eyes exactly over the labels."""
    _need_data()
    path = VIDEOS / "000003M_FNN.avi"
    tag = read_tag(path.with_suffix(".tag"))
    v = 149
    shut = {
        f
        for a, b in tag.blinks
        for f in range(tag_to_video_frame(a, v, tag.frames) + 1, tag_to_video_frame(b, v, tag.frames))
    }

    def fake(index: int, image: np.ndarray) -> FrameResult:
        return FrameResult(face_present=True, num_faces=1, landmarks=scripted_landmarks(index in shut, False))

    s = score_clip(path, fake)
    assert (s.true_events, s.scored_detections, s.matched) == (3, 3, 3)
    assert s.video_frames == v
    # each detection is the scripted closure: the labelled interval less its first and last frame, where a
    # repeated (Indeo null) frame carries the result of the last decoded one
    source: list[int] = []
    for i, _, fresh in rebuilt_frames(path):
        source.append(i if fresh else source[-1])
    expected = []
    for lab in s.labelled:
        frames = [i for i in range(lab.onset_frame, lab.last_frame + 1) if source[i] in shut]
        expected.append((frames[0], frames[-1]))
    assert [(d.onset_frame, d.last_frame) for d in s.detected] == expected


def test_trace_of_a_synthetic_video(tmp_path: Path) -> None:
    """Eyes closed over frames 80-85 and 150-179 (1 s: a long closure), mouth open 200-249 of 300 frames."""
    closed = set(range(80, 86)) | set(range(150, 180))
    video = write_video(tmp_path / "s.avi", 300, closed, set(range(200, 250)))
    trace = trace_clip(video, FakeFace()(), None)
    assert trace.video_frames == 300 and trace.fps == pytest.approx(30.0)
    got = [(e.kind, e.onset_frame, e.last_frame) for e in trace.events]
    assert ("blink", 80, 85) in got and ("long_closure", 150, 179) in got and ("yawn", 200, 249) in got
    assert len(trace.efv) == len(trace.closed_threshold) == 300
    # open eyes EFV = 2 * 18 / (2 * 30) = 0.6, closed 0.8 x 0.6 = 0.48 threshold
    assert trace.efv[10] == pytest.approx(0.6) and trace.efv[82] == pytest.approx(4 / 30)
    assert trace.closed_threshold[0] == pytest.approx(0.48) and trace.closed_threshold[299] == pytest.approx(0.48)


def _score(name: str, labelled: list[tuple[int, int]], detected: list[tuple[int, int]], span: Span) -> ClipScore:
    lab = tuple(Interval(a, b, "blink") for a, b in labelled)
    det = tuple(Interval(a, b, "blink") for a, b in detected)
    return ClipScore(name, 100, 25.0, ClipLabels(lab, span, f"{name}.tag", ""), det, match_events(det, lab, span, 3), 3)


def test_scores_and_reports() -> None:
    a = _score("a.avi", [(10, 14), (40, 44), (70, 75)], [(1, 3), (11, 13), (41, 45), (60, 62)], Span(5, 99))
    b = _score("b.avi", [(10, 14), (30, 33)], [], Span(0, 99))
    c = _score("c.avi", [(10, 14)], [(10, 14)], Span(0, 99))
    # a: detection (1, 3) starts before the span (excluded); 2 matched of 3 scored, 2 of 3 labelled
    assert (a.precision, a.recall) == (pytest.approx(2 / 3), pytest.approx(2 / 3))
    assert (b.precision, b.recall, b.f1) == (1.0, 0.0, 0.0)
    o = overall([a, b, c])
    assert o["precision"] == pytest.approx(3 / 4) and o["recall"] == pytest.approx(3 / 6)
    doc = json.loads(json.dumps(report_json([a, b, c], {"mapping": "ids"})))
    ca = doc["clips"][0]
    assert (ca["true_events"], ca["detected_events"], ca["matched"]) == (3, 3, 2)
    assert ca["matches"] == [{"label": 0, "detection": 1}, {"label": 1, "detection": 2}]
    assert ca["unmatched_labelled"] == [2] and ca["unmatched_detected"] == [3] and ca["excluded_detected"] == [0]
    assert ca["labelled"][2] == {
        "index": 2,
        "kind": "blink",
        "onset_frame": 70,
        "last_frame": 75,
        "onset_s": 2.8,
        "offset_s": 3.04,
        "matched_detection": None,
    }
    assert ca["detected"][0]["scored"] is False and ca["detected"][1]["matched_label"] == 0
    assert ca["span"] == {"first_frame": 5, "last_frame": 99, "start_s": 0.2, "end_s": 4.0}
    assert doc["settings"] == {"mapping": "ids"}
    assert [s.name for s in worst_clips([a, b, c])] == ["b.avi", "a.avi"]
    text = report_text([a, b, c])
    lines = text.splitlines()
    assert lines[4].startswith("overall")
    worst = text[text.index("worst clips:") :]
    assert worst.index("b.avi") < worst.index("a.avi") and "c.avi" not in worst
    assert "missed: blink frames 70-75 (2.80-3.04 s)" in worst
    assert "extra:  blink frames 60-62 (2.40-2.52 s)" in worst


def test_label_spec_format() -> None:
    assert LabelSpec("x/a.CSV").format == "csv" and LabelSpec("x/a.tag").format == "tag"
