"""Event-level blink evaluation against the ZJU Eyeblink ``.tag`` files (protocol: shared/data/SOURCES.md).

1. Rebuild the video's frames from container timestamps: index = round(CAP_PROP_POS_MSEC * fps / 1000),
   repeating the previous frame over the gaps that Indeo "null" frames leave (V frames in all).
2. Run the face stage on each decoded frame (a repeated frame reuses its result), then the per-frame
   features and the temporal stage (timestamps index / fps). Every "blink" and "long_closure" event is a
   detected blink interval [onset frame, last frame].
3. Labelled blinks are runs of tag frames with one blinkID >= 0. Tag frame N (1-based, T annotated
   frames) maps to video frame round((N - 1) * V / T) (Python's round).
4. A detected interval matches a labelled one when they overlap with ``slack`` (3) frames of tolerance;
   each labelled and each detected blink is used at most once (a maximum matching).
   Precision = matches / detected, recall = matches / labelled, F1 their harmonic mean; "overall" pools
   the counts of all clips (micro average).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dms.errors import DmsError
from dms.features import compute_frame_features
from dms.temporal import DriverEvent, DriverMonitor, TemporalConfig
from models.types import FrameResult

VIDEO_SUFFIXES = (".avi", ".mp4", ".mpg", ".mpeg", ".mov", ".mkv", ".m4v", ".webm", ".wmv")
SLACK_FRAMES = 3

# (video frame index, BGR image) -> face-stage result
FrameProcessor = Callable[[int, np.ndarray], FrameResult]


@dataclass(frozen=True)
class TagAnnotation:
    """A parsed .tag file: T annotated frames and the labelled blinks (1-based tag frames, inclusive)."""

    frames: int
    blinks: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class ClipScore:
    name: str
    true_blinks: int
    detected_blinks: int
    matched: int
    video_frames: int
    labelled: tuple[tuple[int, int], ...]  # video frame intervals
    detected: tuple[tuple[int, int], ...]

    @property
    def precision(self) -> float:
        return _ratio(self.matched, self.detected_blinks)

    @property
    def recall(self) -> float:
        return _ratio(self.matched, self.true_blinks)

    @property
    def f1(self) -> float:
        return _f1(self.precision, self.recall)


def _ratio(a: int, b: int) -> float:
    """a / b with the conventions 0/0 = 1 (nothing to find, nothing claimed)."""
    return 1.0 if b == 0 else a / b


def _f1(p: float, r: float) -> float:
    return 0.0 if p + r <= 0.0 else 2.0 * p * r / (p + r)


def read_tag(path: Path) -> TagAnnotation:
    """Parse a ZJU/blinkmatters .tag file (rows ``frameID:blinkID:...`` between ``#start`` and ``#end``)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise DmsError(f"cannot read tag file {path}: {exc.strerror or exc}") from exc
    rows: list[tuple[int, int]] = []
    inside = False
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line == "#start":
            inside = True
            continue
        if line == "#end":
            break
        if not inside or not line or line.startswith("#"):
            continue
        parts = line.split(":")
        try:
            if len(parts) < 2:
                raise ValueError
            rows.append((int(parts[0]), int(parts[1])))
        except ValueError:
            raise DmsError(f"{path}:{lineno}: not a tag row 'frameID:blinkID:...': {line[:40]!r}") from None
    if not rows:
        raise DmsError(f"{path}: no annotated frames between #start and #end")
    blinks: list[tuple[int, int]] = []
    cur_id, start, last = -1, 0, 0
    for frame, blink in rows:
        if blink != cur_id or frame != last + 1:
            if cur_id >= 0:
                blinks.append((start, last))
            cur_id, start = blink, frame
        last = frame
    if cur_id >= 0:
        blinks.append((start, last))
    return TagAnnotation(frames=len(rows), blinks=tuple(blinks))


def tag_to_video_frame(n: int, video_frames: int, tag_frames: int) -> int:
    """Tag frame N (1-based) -> video frame round((N - 1) V / T)."""
    return int(round((n - 1) * video_frames / tag_frames))


def match_count(
    detected: list[tuple[int, int]], labelled: list[tuple[int, int]], slack: int = SLACK_FRAMES
) -> int:
    """Size of a maximum one-to-one matching between detected and labelled intervals (inclusive frame
    ranges), where a pair may match when the intervals overlap within ``slack`` frames (Kuhn's augmenting
    paths; blinks per clip are few, so the O(V E) cost is nothing)."""
    adj = [
        [j for j, (l0, l1) in enumerate(labelled) if d0 <= l1 + slack and l0 <= d1 + slack]
        for d0, d1 in detected
    ]
    owner: list[int | None] = [None] * len(labelled)

    def augment(i: int, seen: set[int]) -> bool:
        for j in adj[i]:
            if j in seen:
                continue
            seen.add(j)
            k = owner[j]
            if k is None or augment(k, seen):
                owner[j] = i
                return True
        return False

    return sum(augment(i, set()) for i in range(len(detected)))


def find_clips(root: Path) -> list[Path]:
    """Videos under ``root`` (recursively; or ``root`` itself) with a same-named .tag file beside them."""
    root = Path(root)
    if not root.exists():
        raise DmsError(f"no such file or directory: {root}")
    candidates = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return [p for p in candidates if p.suffix.lower() in VIDEO_SUFFIXES and p.with_suffix(".tag").is_file()]


def rebuilt_frames(path: Path) -> Iterator[tuple[int, np.ndarray, bool]]:
    """(video index, image, decoded-here) for every rebuilt frame, gaps filled with the previous image."""
    from dms.sources import open_source

    with open_source(path) as src:
        fps = src.fps
        if fps is None:
            raise DmsError(
                f"{path}: the container gives no frame rate; cannot rebuild frames from timestamps"
            )
        last_index = -1
        last_image: np.ndarray | None = None
        for frame in src:
            index = int(round(frame.timestamp_s * fps))
            if index <= last_index:
                index = last_index + 1  # two decoded frames on one slot: keep both, in order
            if last_image is not None:
                for k in range(last_index + 1, index):
                    yield k, last_image, False
            yield index, frame.image, True
            last_index, last_image = index, frame.image


def _video_fps(path: Path) -> float:
    from dms.sources import open_source

    with open_source(path) as src:
        if src.fps is None:
            raise DmsError(f"{path}: the container gives no frame rate")
        return float(src.fps)


def detect_blinks(
    path: Path, process: FrameProcessor, config: TemporalConfig | None = None
) -> tuple[list[DriverEvent], int]:
    """Blink and long-closure events of one clip (frame indices = rebuilt video frames) and V."""
    fps = _video_fps(path)
    monitor = DriverMonitor(config)
    events: list[DriverEvent] = []
    result: FrameResult | None = None
    count = 0
    for index, image, fresh in rebuilt_frames(path):
        if fresh or result is None:
            result = process(index, image)
        state = monitor.update(index / fps, compute_frame_features(result), frame_index=index)
        events.extend(state.new_events)
        count = index + 1
    events.extend(monitor.finish((count) / fps))
    return [e for e in events if e.kind in ("blink", "long_closure")], count


def score_clip(path: Path, process: FrameProcessor, config: TemporalConfig | None = None) -> ClipScore:
    tag = read_tag(path.with_suffix(".tag"))
    events, v = detect_blinks(path, process, config)
    labelled = [
        (tag_to_video_frame(a, v, tag.frames), tag_to_video_frame(b, v, tag.frames)) for a, b in tag.blinks
    ]
    detected = [
        (int(e.onset_frame if e.onset_frame is not None else 0), int(e.offset_frame or e.onset_frame or 0))
        for e in events
    ]
    return ClipScore(
        name=path.name,
        true_blinks=len(labelled),
        detected_blinks=len(detected),
        matched=match_count(detected, labelled),
        video_frames=v,
        labelled=tuple(labelled),
        detected=tuple(detected),
    )


def overall(scores: list[ClipScore]) -> dict[str, float]:
    matched = sum(s.matched for s in scores)
    p = _ratio(matched, sum(s.detected_blinks for s in scores))
    r = _ratio(matched, sum(s.true_blinks for s in scores))
    return {"precision": p, "recall": r, "f1": _f1(p, r)}


def face_stage_processor(device: str = "cpu", config: Any = None) -> FrameProcessor:
    """The project's face stage (dms.face) as a FrameProcessor (``config``: a FaceStageConfig or None)."""
    try:
        from dms.face import FaceStage, FaceStageConfig
    except ImportError as exc:
        raise DmsError(f"the face stage (dms.face) is not available: {exc}") from exc
    stage = FaceStage(config if config is not None else FaceStageConfig(), device=device)

    def process(index: int, image: np.ndarray) -> FrameResult:
        return stage.process(image)

    return process


def report_json(scores: list[ClipScore]) -> dict[str, object]:
    return {
        "clips": [
            {
                "name": s.name,
                "precision": s.precision,
                "recall": s.recall,
                "f1": s.f1,
                "true_blinks": s.true_blinks,
                "detected_blinks": s.detected_blinks,
            }
            for s in scores
        ],
        "overall": overall(scores),
    }


def report_text(scores: list[ClipScore]) -> str:
    width = max([len(s.name) for s in scores] + [7])
    lines = [f"{'clip':<{width}}  precision  recall     f1  true  detected"]
    for s in scores:
        lines.append(
            f"{s.name:<{width}}  {s.precision:9.3f}  {s.recall:6.3f}  {s.f1:5.3f}  {s.true_blinks:4d}  "
            f"{s.detected_blinks:8d}"
        )
    o = overall(scores)
    lines.append(
        f"{'overall':<{width}}  {o['precision']:9.3f}  {o['recall']:6.3f}  {o['f1']:5.3f}  "
        f"{sum(s.true_blinks for s in scores):4d}  {sum(s.detected_blinks for s in scores):8d}"
    )
    return "\n".join(lines)


__all__ = [
    "ClipScore",
    "TagAnnotation",
    "detect_blinks",
    "face_stage_processor",
    "find_clips",
    "match_count",
    "overall",
    "read_tag",
    "rebuilt_frames",
    "report_json",
    "report_text",
    "score_clip",
    "tag_to_video_frame",
]
