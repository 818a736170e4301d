"""Event-level evaluation of the driver-monitoring stage against labels (protocol: README "Evaluation").

1. Rebuild the video's frames from container timestamps: index = round(CAP_PROP_POS_MSEC * fps / 1000),
   repeating the previous frame over the gaps that Indeo "null" frames leave (V frames in all).
2. Run the face stage on each decoded frame (a repeated frame reuses its result), then the per-frame
   features and the temporal stage (timestamps index / fps). The events the temporal stage emits (blink,
   long closure, yawn, look-away, ...) are detected intervals [onset frame, last frame].
3. Labels: a ``.tag`` file (labelled blinks are runs of rows with one blinkID >= 0) or a CSV of intervals in
   seconds (``dms.labels``). Tag frame N maps to video frame round((N - b) V / T), b the ID of the clip's
   first frame (1, or 0 for files numbered from 0); T is the ID range last_id - b + 1 (``mapping="ids"``,
   the default) or the number of rows (``mapping="rows"``). The annotated span runs from the first to the
   last annotated frame; a CSV covers the whole video. A CSV time t maps to video frame round(t fps).
4. Only detections whose onset lies inside the span are scored; they match labelled intervals one to one
   with ``slack_frames`` (3) of tolerance (``dms.eval.match``). Precision = matches / scored detections,
   recall = matches / labelled, F1 their harmonic mean; "overall" pools the counts of all clips.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from dms.errors import DmsError
from dms.eval.match import Interval, MatchResult, Span, f1_score, match_events, ratio
from dms.features import compute_frame_features
from dms.labels import LabelInterval, TagAnnotation, read_interval_csv, read_tag
from dms.state.temporal import DriverEvent, DriverMonitor, EventKind, TemporalConfig
from models.types import FrameResult

VIDEO_SUFFIXES = (".avi", ".mp4", ".mpg", ".mpeg", ".mov", ".mkv", ".m4v", ".webm", ".wmv")
SLACK_FRAMES = 3
Mapping = Literal["ids", "rows"]
MAPPINGS: tuple[str, ...] = get_args(Mapping)
DEFAULT_MAPPING: Mapping = "ids"
EVENT_KINDS: tuple[str, ...] = get_args(EventKind)  # every kind the temporal stage emits
BLINK_KINDS: tuple[str, ...] = ("blink", "long_closure")  # a labelled blink may be a long closure
# the tag annotates T frames of a V-frame video; far outside this ratio the pair is wrong
_TAG_RATIO_LIMITS = (0.5, 2.0)

# (video frame index, BGR image) -> face-stage result
FrameProcessor = Callable[[int, np.ndarray], FrameResult]


@dataclass(frozen=True)
class ClipTrace:
    """What the pipeline saw in one clip: per-frame eye signals on the rebuilt frame grid and the events."""

    name: str
    fps: float
    video_frames: int  # V
    efv_left: tuple[float, ...]  # NaN where no face / undefined
    efv_right: tuple[float, ...]
    efv: tuple[float, ...]
    closed_threshold: tuple[float, ...]  # close_ratio x the open-eye level in use at that frame (NaN: unknown)
    events: tuple[DriverEvent, ...]

    def seconds(self, frame: int) -> float:
        return frame / self.fps


@dataclass(frozen=True)
class ClipLabels:
    """Labelled intervals of one clip on the video frame grid, the span they cover and where they came from."""

    intervals: tuple[Interval, ...]
    span: Span
    source: str  # the label file
    detail: str  # e.g. "tag ids 1-142 (142 rows), T = 142 (ids)"


@dataclass(frozen=True)
class ClipScore:
    """One clip scored: labelled and detected intervals (video frames), the span and the matching."""

    name: str
    video_frames: int
    fps: float
    labels: ClipLabels
    detected: tuple[Interval, ...]
    match: MatchResult
    slack_frames: int

    @property
    def labelled(self) -> tuple[Interval, ...]:
        return self.labels.intervals

    @property
    def true_events(self) -> int:
        return len(self.labels.intervals)

    @property
    def scored_detections(self) -> int:
        return self.match.matched + len(self.match.unmatched_detected)

    @property
    def matched(self) -> int:
        return self.match.matched

    @property
    def precision(self) -> float:
        return ratio(self.matched, self.scored_detections)

    @property
    def recall(self) -> float:
        return ratio(self.matched, self.true_events)

    @property
    def f1(self) -> float:
        return f1_score(self.precision, self.recall)


def tag_to_video_frame(n: int, video_frames: int, tag_frames: int, id_base: int = 1) -> int:
    """Tag frame N -> video frame round((N - b) V / T) (Python's round), b = the ID of the first frame."""
    return int(round((n - id_base) * video_frames / tag_frames))


def tag_frames_for(tag: TagAnnotation, mapping: Mapping) -> int:
    """T of the mapping: the ID range (``ids``) or the number of annotated rows (``rows``)."""
    if mapping == "ids":
        return tag.id_range
    if mapping == "rows":
        return tag.frames
    raise DmsError(f"unknown mapping {mapping!r} (choose from {', '.join(MAPPINGS)})")


def labels_from_tag(tag: TagAnnotation, video_frames: int, mapping: Mapping = DEFAULT_MAPPING) -> ClipLabels:
    """The tag's blinks and annotated span on the video's frame grid."""
    t = tag_frames_for(tag, mapping)
    lo, hi = _TAG_RATIO_LIMITS
    if not lo <= t / video_frames <= hi:
        raise DmsError(
            f"{tag.path}: the tag annotates {t} frames but the video has {video_frames}: not this video's labels?"
        )

    def to_video(n: int) -> int:
        return min(video_frames - 1, max(0, tag_to_video_frame(n, video_frames, t, tag.id_base)))

    intervals = tuple(Interval(to_video(a), to_video(b), "blink") for a, b in tag.blinks)
    span = Span(to_video(tag.first_id), to_video(tag.last_id))
    detail = f"tag ids {tag.first_id}-{tag.last_id} ({tag.frames} rows), T = {t} ({mapping})"
    return ClipLabels(intervals, span, tag.path, detail)


def labels_from_csv(
    rows: tuple[LabelInterval, ...], source: str, fps: float, video_frames: int, kinds: tuple[str, ...]
) -> ClipLabels:
    """The CSV rows of the asked kinds (rows without a kind count as the first asked kind) on the frame grid;
    the span is the whole video."""
    duration_s = video_frames / fps
    out: list[Interval] = []
    for r in rows:
        kind = r.kind if r.kind is not None else kinds[0]
        if kind not in kinds:
            continue
        if r.start_s >= duration_s:
            raise DmsError(
                f"{source}: interval {r.start_s:g}-{r.end_s:g} s starts after the video ({duration_s:.2f} s)"
            )
        a = min(video_frames - 1, int(round(r.start_s * fps)))
        b = min(video_frames - 1, max(a, int(round(r.end_s * fps))))
        out.append(Interval(a, b, kind))
    out.sort(key=lambda iv: (iv.onset_frame, iv.last_frame))
    detail = f"csv, {len(out)} of {len(rows)} intervals of kind {','.join(kinds)}"
    return ClipLabels(tuple(out), Span(0, video_frames - 1), source, detail)


@dataclass(frozen=True)
class LabelSpec:
    """Where a clip's labels are: a .tag or .csv file (format from the suffix)."""

    path: str

    @property
    def format(self) -> Literal["tag", "csv"]:
        return "csv" if Path(self.path).suffix.lower() == ".csv" else "tag"


def load_labels(
    spec: LabelSpec, trace: ClipTrace, kinds: tuple[str, ...], mapping: Mapping = DEFAULT_MAPPING
) -> ClipLabels:
    if spec.format == "csv":
        return labels_from_csv(read_interval_csv(Path(spec.path)), spec.path, trace.fps, trace.video_frames, kinds)
    if not set(kinds) & set(BLINK_KINDS):
        raise DmsError(f"{spec.path}: a .tag file labels blinks; it cannot score {','.join(kinds)}")
    return labels_from_tag(read_tag(Path(spec.path)), trace.video_frames, mapping)


def check_labels(spec: LabelSpec, kinds: tuple[str, ...] = BLINK_KINDS) -> None:
    """Read the label file once before any video work (raises DmsError on a missing or corrupt one, or on a
    .tag asked for kinds other than blinks)."""
    if spec.format == "csv":
        read_interval_csv(Path(spec.path))
        return
    if not set(kinds) & set(BLINK_KINDS):
        raise DmsError(f"{spec.path}: a .tag file labels blinks; it cannot score {','.join(kinds)}")
    read_tag(Path(spec.path))


def detected_intervals(trace: ClipTrace, kinds: tuple[str, ...]) -> tuple[Interval, ...]:
    out = [
        Interval(
            int(e.onset_frame if e.onset_frame is not None else 0),
            int(e.last_frame if e.last_frame is not None else (e.onset_frame or 0)),
            e.kind,
        )
        for e in trace.events
        if e.kind in kinds
    ]
    return tuple(sorted(out, key=lambda iv: (iv.onset_frame, iv.last_frame)))


def score_trace(
    trace: ClipTrace,
    spec: LabelSpec,
    kinds: tuple[str, ...] = BLINK_KINDS,
    mapping: Mapping = DEFAULT_MAPPING,
    slack_frames: int = SLACK_FRAMES,
) -> ClipScore:
    labels = load_labels(spec, trace, kinds, mapping)
    detected = detected_intervals(trace, kinds)
    match = match_events(detected, labels.intervals, labels.span, slack_frames)
    return ClipScore(trace.name, trace.video_frames, trace.fps, labels, detected, match, slack_frames)


def find_clips(root: Path, label_suffix: str = ".tag") -> list[Path]:
    """Videos under ``root`` (recursively; or ``root`` itself) with a same-named label file beside them."""
    root = Path(root)
    if not root.exists():
        raise DmsError(f"no such file or directory: {root}")
    candidates = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file())
    return [p for p in candidates if p.suffix.lower() in VIDEO_SUFFIXES and p.with_suffix(label_suffix).is_file()]


def rebuilt_frames(path: Path) -> Iterator[tuple[int, np.ndarray, bool]]:
    """(video index, image, decoded-here) for every rebuilt frame, gaps filled with the previous image."""
    # lazy: loads OpenCV (start-up time)
    from dms.sources import open_source

    with open_source(path) as src:
        fps = src.fps
        if fps is None:
            raise DmsError(f"{path}: the container gives no frame rate; cannot rebuild frames from timestamps")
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
    # lazy: loads OpenCV (start-up time)
    from dms.sources import open_source

    with open_source(path) as src:
        if src.fps is None or not src.fps > 0:
            raise DmsError(f"{path}: the container gives no frame rate")
        return float(src.fps)


def trace_clip(
    path: Path,
    process: FrameProcessor,
    config: TemporalConfig | None = None,
    on_frames: Callable[[int], None] | None = None,
) -> ClipTrace:
    """Run the face stage (``process``), features and temporal stage over the rebuilt frames of one clip.
    ``on_frames(n)`` is told every few frames how many more frames are done (progress)."""
    cfg = config if config is not None else TemporalConfig()
    fps = _video_fps(path)
    monitor = DriverMonitor(cfg)
    events: list[DriverEvent] = []
    result: FrameResult | None = None
    left: list[float] = []
    right: list[float] = []
    both: list[float] = []
    level: list[float] = []
    first_calibrated: int | None = None
    pending = 0
    for index, image, fresh in rebuilt_frames(path):
        if fresh or result is None:
            result = process(index, image)
        f = compute_frame_features(result)
        state = monitor.update(index / fps, f, frame_index=index)
        events.extend(state.new_events)
        left.append(float(f.efv_left) if f is not None else float("nan"))
        right.append(float(f.efv_right) if f is not None else float("nan"))
        both.append(float(f.efv) if f is not None else float("nan"))
        level.append(float(state.open_eye_level))
        if first_calibrated is None and state.calibrated:
            first_calibrated = index
        pending += 1
        if on_frames is not None and pending >= 10:
            on_frames(pending)
            pending = 0
    if on_frames is not None and pending:
        on_frames(pending)
    count = len(both)
    if count == 0:
        raise DmsError(f"{path}: no decodable frames")
    events.extend(monitor.finish(count / fps))
    if first_calibrated is None and monitor.calibrated:  # calibrated by finish(): the final level
        first_calibrated = count
        level = [float(monitor.open_level)] * count
    if first_calibrated is not None and first_calibrated < count:
        # the calibration frames are replayed with the level reached at calibration, not the provisional one
        level[:first_calibrated] = [level[first_calibrated]] * first_calibrated
    thresh = tuple(cfg.close_ratio * v if np.isfinite(v) else float("nan") for v in level)
    return ClipTrace(path.name, fps, count, tuple(left), tuple(right), tuple(both), thresh, tuple(events))


def score_clip(
    path: Path,
    process: FrameProcessor,
    config: TemporalConfig | None = None,
    *,
    labels: Path | None = None,
    kinds: tuple[str, ...] = BLINK_KINDS,
    mapping: Mapping = DEFAULT_MAPPING,
    slack_frames: int = SLACK_FRAMES,
) -> ClipScore:
    """Trace and score one clip (labels: ``labels`` or the .tag beside the video)."""
    spec = LabelSpec(str(labels if labels is not None else path.with_suffix(".tag")))
    return score_trace(trace_clip(path, process, config), spec, kinds, mapping, slack_frames)


def overall(scores: list[ClipScore]) -> dict[str, float]:
    matched = sum(s.matched for s in scores)
    p = ratio(matched, sum(s.scored_detections for s in scores))
    r = ratio(matched, sum(s.true_events for s in scores))
    return {"precision": p, "recall": r, "f1": f1_score(p, r)}


def face_stage_processor(device: str = "cpu", config: Any = None) -> FrameProcessor:
    """The project's face stage (dms.face) as a FrameProcessor (``config``: a FaceStageConfig or None)."""
    try:
        # lazy: loads OpenCV, torch (start-up time)
        from dms.face import FaceStage, FaceStageConfig
    except ImportError as exc:
        raise DmsError(f"the face stage (dms.face) is not available: {exc}") from exc
    stage = FaceStage(config if config is not None else FaceStageConfig(), device=device)

    def process(index: int, image: np.ndarray) -> FrameResult:
        return stage.process(image)

    return process


__all__ = [
    "BLINK_KINDS",
    "DEFAULT_MAPPING",
    "EVENT_KINDS",
    "MAPPINGS",
    "ClipLabels",
    "ClipScore",
    "ClipTrace",
    "LabelSpec",
    "check_labels",
    "TagAnnotation",
    "detected_intervals",
    "face_stage_processor",
    "find_clips",
    "labels_from_csv",
    "labels_from_tag",
    "load_labels",
    "overall",
    "read_tag",
    "rebuilt_frames",
    "score_clip",
    "score_trace",
    "tag_frames_for",
    "tag_to_video_frame",
    "trace_clip",
]
