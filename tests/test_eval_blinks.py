"""Blink evaluation: .tag parsing, frame mapping, event matching, frame rebuilding (no face stage)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.eval_blinks import (
    ClipScore,
    find_clips,
    match_count,
    overall,
    read_tag,
    rebuilt_frames,
    report_json,
    report_text,
    score_clip,
    tag_to_video_frame,
)
from models.types import LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
VIDEOS = DATA / "videos"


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
    tag = read_tag(VIDEOS / f"{clip}.tag")
    assert tag.frames == frames
    assert list(tag.blinks) == blinks


def test_read_tag_errors(tmp_path: Path) -> None:
    p = tmp_path / "x.tag"
    p.write_text("#start\n1:-1:X\nnot a row\n#end\n")
    with pytest.raises(DmsError, match=r"x.tag:3: not a tag row"):
        read_tag(p)
    p.write_text("#start\n#end\n")
    with pytest.raises(DmsError, match="no annotated frames"):
        read_tag(p)
    with pytest.raises(DmsError, match="cannot read"):
        read_tag(tmp_path / "missing.tag")


def test_read_tag_splits_adjacent_blinks_by_id(tmp_path: Path) -> None:
    rows = [(1, -1), (2, 0), (3, 0), (4, 1), (5, 1), (6, -1), (7, 2)]
    p = tmp_path / "y.tag"
    p.write_text("#start\n" + "\n".join(f"{a}:{b}:X:X:X:X:X" for a, b in rows) + "\n#end\n")
    assert read_tag(p).blinks == ((2, 3), (4, 5), (7, 7))


def test_tag_to_video_frame() -> None:
    # round((N - 1) V / T) with V = 149, T = 142
    assert tag_to_video_frame(1, 149, 142) == 0
    assert tag_to_video_frame(24, 149, 142) == round(23 * 149 / 142) == 24
    assert tag_to_video_frame(139, 149, 142) == round(138 * 149 / 142) == 145


def test_match_count_slack_and_one_to_one() -> None:
    assert match_count([(10, 12)], [(15, 18)]) == 1  # gap of 3 frames: within slack
    assert match_count([(10, 11)], [(15, 18)]) == 0  # gap of 4 frames
    assert match_count([(10, 12), (13, 14)], [(10, 14)]) == 1  # two detections, one blink
    assert match_count([(10, 20)], [(10, 12), (15, 18)]) == 1  # one detection covering two blinks
    assert match_count([(10, 14), (16, 18)], [(12, 16), (17, 19)]) == 2
    # a maximum matching, not greedy by overlap: greedy would pair (10, 20) with (10, 20) and stop at 1
    assert match_count([(10, 20), (5, 8)], [(10, 20), (21, 23)]) == 2
    assert match_count([], [(1, 2)]) == 0


def test_scores_and_reports() -> None:
    a = ClipScore("a.avi", 4, 5, 4, 100, (), ())
    b = ClipScore("b.avi", 2, 0, 0, 100, (), ())
    assert (a.precision, a.recall) == (0.8, 1.0)
    assert a.f1 == pytest.approx(2 * 0.8 / 1.8)
    assert (b.precision, b.recall, b.f1) == (1.0, 0.0, 0.0)
    o = overall([a, b])
    assert o["precision"] == pytest.approx(4 / 5) and o["recall"] == pytest.approx(4 / 6)
    doc = json.loads(json.dumps(report_json([a, b])))
    assert set(doc) == {"clips", "overall"}
    assert set(doc["clips"][0]) == {"name", "precision", "recall", "f1", "true_blinks", "detected_blinks"}
    assert set(doc["overall"]) == {"precision", "recall", "f1"}
    text = report_text([a, b])
    assert "a.avi" in text and text.splitlines()[-1].startswith("overall")


def test_find_clips_recursive(tmp_path: Path) -> None:
    (tmp_path / "s" / "t").mkdir(parents=True)
    for rel in ("a.avi", "a.tag", "s/b.mp4", "s/b.tag", "s/t/c.mpg", "s/no_tag.avi", "s/t/c.tag", "d.tag"):
        (tmp_path / rel).write_bytes(b"")
    assert [p.name for p in find_clips(tmp_path)] == ["a.avi", "b.mp4", "c.mpg"]
    assert [p.name for p in find_clips(VIDEOS)] == ["000003M_FNN.avi", "000003M_UNN.avi", "000009M_FTN.avi"]
    with pytest.raises(DmsError):
        find_clips(tmp_path / "nope")


def test_rebuilt_frames_fill_indeo_null_frames() -> None:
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
    # a repeated frame is the previous image
    k = next(i for i, _, fresh in frames if not fresh)
    assert np.array_equal(frames[k][1], frames[k - 1][1])


def test_score_clip_with_scripted_landmarks() -> None:
    """The whole chain with a fake face stage that closes the eyes exactly over the labelled blinks."""
    path = VIDEOS / "000003M_FNN.avi"
    tag = read_tag(path.with_suffix(".tag"))
    v = 149
    shut = {
        f
        for a, b in tag.blinks
        for f in range(tag_to_video_frame(a, v, tag.frames) + 1, tag_to_video_frame(b, v, tag.frames))
    }
    rng = np.random.default_rng(0)
    base = rng.normal(0, 1, (468, 3)) * 40 + 200

    def fake(index: int, image: np.ndarray) -> FrameResult:
        lm = base.copy()
        for idx, cx in ((RIGHT_EYE_IDX, 150.0), (LEFT_EYE_IDX, 250.0)):
            h = 2.0 if index in shut else 9.0
            pts = [
                (cx - 15, 100),
                (cx - 5, 100 - h),
                (cx + 5, 100 - h),
                (cx + 15, 100),
                (cx + 5, 100 + h),
                (cx - 5, 100 + h),
            ]
            lm[list(idx), :2] = pts
        return FrameResult(face_present=True, num_faces=1, landmarks=lm)

    s = score_clip(path, fake)
    assert (s.true_blinks, s.detected_blinks, s.matched) == (3, 3, 3)
    assert s.video_frames == v
