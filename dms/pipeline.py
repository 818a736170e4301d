"""The driver-monitoring pipeline: frames -> face stage -> features -> temporal state -> fuzzy R.

Stages and threads: the source decodes in its own thread behind a bounded hand-over (:mod:`dms.sources`);
the consumer thread runs face stage (detector/tracking + landmarks), per-frame features, the temporal
driver monitor and the fuzzy estimator, and times each with ``time.perf_counter``. ``latency_ms`` is from
the frame's ``capture_wall_s`` (decode in recorded mode, release of the frame in live mode, capture for a
camera) to the moment R is available.

Python API::

    from dms.pipeline import iter_records, iter_pipeline
    for record in iter_records("clip.mp4"):          # FrameRecord per processed frame
        ...
    for item in iter_pipeline("clip.mp4", live=True):  # item.record, item.frame, item.face, item.state, ...
        ...

Recorded vs live runs of one file: a live run processes a subset of the frames (the newest at each moment),
and each processed frame has the same ``frame_index`` and ``timestamp_s`` as in the recorded run. The
per-frame columns (face stage, EFV, MFV, H_F, head pose) agree on every frame both runs processed only if
the face stage's result for a frame does not depend on which earlier frames it saw; a tracking face stage
does (the tracking ROI comes from the previous processed frame), so :class:`DmsPipeline` can run the face
stage in ``per_frame`` mode (``[pipeline] face_mode``): tracking state is reset before every frame, which
makes each result a pure function of the frame. The windowed temporal columns (PERCLOS, blink/closure state,
R) integrate over the frames that were processed, so they agree exactly only where no frame was dropped.

Batching: a recorded source (not live, not a camera) in per_frame mode runs the face stage on ``[pipeline]
batch_frames`` frames at a time (:mod:`dms.batch.face_batch`), with the same results as frame by frame; features,
temporal state, estimate and the yielded items stay per frame.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dms.config import DmsConfig, load_config
from dms.errors import DmsError
from dms.estimator import FuzzyReactionEstimator, ReactionEstimate
from dms.features import FrameFeatures, compute_frame_features
from dms.gaze import Gaze, frame_gaze
from dms.records import STATUS_COLUMNS, FrameRecord
from dms.sources import CaptureFactory, Frame, FrameSource, open_source
from dms.state.driver_states import DriverStatesTracker, DriverStatus, StateEvent
from dms.state.snapshot import DriverSnapshot
from dms.state.temporal import DriverEvent, DriverMonitor, TemporalState
from models.types import FrameResult

if TYPE_CHECKING:
    from dms.face import FaceStage
    from dms.state.snapshot import DriverSnapshot

log = logging.getLogger("hmvfas.dms")


class FaceStageLike(Protocol):
    """``dms.face.FaceStage``: one frame in, one face result out; ``reset`` forgets the tracked face."""

    def process(self, frame_bgr: np.ndarray) -> FrameResult: ...

    def reset(self) -> None: ...


@runtime_checkable
class PathRecording(Protocol):
    """A face stage that says which path its networks run on (``dms.face.FaceStage``)."""

    def path_record(self) -> dict[str, Any] | None: ...


def face_stage_record(stage: object) -> dict[str, Any] | None:
    """``summary.json``'s ``face_stage``: which path each face network runs on, at which instruction-set level,
    and why (measured timings, the cache, or the configuration; models/path_choice.py); None for a stage that
    does not say (an injected one)."""
    return stage.path_record() if isinstance(stage, PathRecording) else None


class BatchFaceStageLike(Protocol):
    def process_batch(self, frames_bgr: Sequence[np.ndarray]) -> list[FrameResult]: ...


class MonitorLike(Protocol):
    """``dms.state.temporal.DriverMonitor``."""

    def update(
        self,
        timestamp_s: float,
        features: FrameFeatures | None,
        frame_index: int | None = None,
        gaze: Gaze | None = None,
    ) -> TemporalState: ...

    def finish(self, timestamp_s: float | None = None) -> list[DriverEvent]: ...


class EstimatorLike(Protocol):
    """``dms.estimator.FuzzyReactionEstimator``."""

    def estimate(self, state: TemporalState, features: FrameFeatures | None) -> ReactionEstimate: ...


@dataclass(frozen=True)
class PipelineItem:
    """Everything the pipeline produced for one frame (for visualisation and the bridge)."""

    record: FrameRecord
    frame: Frame
    face: FrameResult
    features: FrameFeatures | None
    state: TemporalState
    estimate: ReactionEstimate
    events: list[DriverEvent] = field(default_factory=list)  # completed on this frame
    status: DriverStatus | None = None  # driver states, awareness and warning level (dms.state.driver_states)
    state_events: list[StateEvent] = field(default_factory=list)  # driver-state events completed on this frame


def _opt(value: float | None) -> float | None:
    """``value`` when it is a finite number, else None (a CSV cell left empty)."""
    if value is None:
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def resolve_device(spec: str) -> str:
    """ "auto" -> "cuda" or "cpu" (what the face networks will actually use); ModelError when unavailable."""
    # lazy: loads torch (start-up time)
    from models.device import select_device

    return str(select_device(spec))


def build_face_stage(cfg: DmsConfig, device: str | None = None) -> FaceStage:
    """The configured ``dms.face.FaceStage`` on ``device`` (default: ``[pipeline] device``)."""
    # lazy: loads torch (start-up time)
    from dms.face import FaceStage
    from models.device import configure_threads

    configure_threads(cfg.pipeline.torch_threads)
    return FaceStage(
        cfg.face, resolve_device(device or cfg.pipeline.device), per_frame=cfg.pipeline.face_mode == "per_frame"
    )


def _build_estimator(cfg: DmsConfig) -> EstimatorLike:
    est: EstimatorLike = FuzzyReactionEstimator.from_toml(cfg.rules_path)
    return est


def _build_monitor(cfg: DmsConfig) -> MonitorLike:
    mon: MonitorLike = DriverMonitor(cfg.temporal, cfg.states)
    return mon


def _compute_features(face: FrameResult) -> FrameFeatures | None:
    return compute_frame_features(face)


class DmsPipeline:
    """One driver's pipeline state (face tracking, temporal monitor, estimator). Not thread-safe.

    Stages can be injected (tests, other front-ends); by default they are built from ``config``.
    """

    def __init__(
        self,
        config: DmsConfig | None = None,
        *,
        device: str | None = None,
        face_stage: FaceStageLike | None = None,
        monitor: MonitorLike | None = None,
        estimator: EstimatorLike | None = None,
        features_fn: Callable[[FrameResult], FrameFeatures | None] | None = None,
    ) -> None:
        self.config = config if config is not None else load_config(None)
        spec = device or self.config.pipeline.device
        # the device actually used ("auto" resolved); an injected stage is described by the spec
        self.device = resolve_device(spec) if face_stage is None else spec
        log.debug("device %s (asked for %s: --device, else [pipeline] device)", self.device, spec)
        self.face_stage: FaceStageLike = (
            face_stage if face_stage is not None else build_face_stage(self.config, self.device)
        )
        self.monitor = monitor if monitor is not None else _build_monitor(self.config)
        self.estimator = estimator if estimator is not None else _build_estimator(self.config)
        self.features_fn = features_fn or _compute_features
        self.per_frame_face = self.config.pipeline.face_mode == "per_frame"
        self.batch_frames = self.config.pipeline.batch_frames
        # recorded sources in per_frame mode go through the networks in batches (dms/batch/face_batch.py); an
        # injected stage that is not a FaceStage runs frame by frame
        self.batched_face: BatchFaceStageLike | None = None
        if self.per_frame_face and self.batch_frames > 1:
            # lazy: loads torch (start-up time)
            from dms.batch.face_batch import BatchedFaceStage
            from dms.face import FaceStage

            if isinstance(self.face_stage, FaceStage) and BatchedFaceStage.supports(self.face_stage):
                self.batched_face = BatchedFaceStage(self.face_stage)
        cfg_t = self.config.temporal
        self.states = DriverStatesTracker(self.config.states, cfg_t.long_closure_s, cfg_t.max_gap_s)
        self.events: list[DriverEvent] = []
        self.state_events: list[StateEvent] = []  # every driver-state event so far (finish() adds the open ones)
        self.finished_state_events: list[StateEvent] = []  # those closed by finish()
        self.last_timestamp_s: float | None = None
        self.frames_processed = 0
        self._finished = False

    def _face(self, image: np.ndarray) -> FrameResult:
        if self.per_frame_face:
            self.face_stage.reset()
        return self.face_stage.process(image)

    def process(self, frame: Frame) -> PipelineItem:
        """Run every stage on one frame."""
        t0 = time.perf_counter()
        face = self._face(frame.image)
        return self._after_face(frame, face, (time.perf_counter() - t0) * 1000.0)

    def process_batch(self, frames: Sequence[Frame]) -> Iterator[PipelineItem]:
        """Every stage on consecutive frames of one recorded source: the face stage on all of them at once
        (per_frame mode with a batching face stage; else frame by frame), then features, temporal state and
        estimate one frame at a time as the items are taken (so stopping after an item leaves the later frames
        unprocessed). Each frame's ``face_ms`` is its share of the batch's face-stage time."""
        if self.batched_face is None or len(frames) < 2:
            for f in frames:
                yield self.process(f)
            return
        t0 = time.perf_counter()
        faces = self.batched_face.process_batch([f.image for f in frames])
        face_ms = (time.perf_counter() - t0) * 1000.0 / len(frames)
        for f, face in zip(frames, faces, strict=True):
            yield self._after_face(f, face, face_ms)

    def will_batch(self, source: FrameSource) -> bool:
        """Whether ``run`` batches this source: a recorded one (not live, not a camera) with a batching stage."""
        return self.batched_face is not None and not source.live and source.kind != "camera"

    def _after_face(self, frame: Frame, face: FrameResult, face_ms: float) -> PipelineItem:
        """Features, temporal state, estimate and the record of a frame whose face result is known."""
        t1 = time.perf_counter()
        feats = self.features_fn(face) if face.face_present else None
        t2 = time.perf_counter()
        gaze = frame_gaze(face, feats, self.config.states.eye_gaze_gain)
        state = self.monitor.update(frame.timestamp_s, feats, frame.index, gaze)
        est = self.estimator.estimate(state, feats)
        status, state_events = self.states.observe(state, gaze, frame.index)
        t3 = time.perf_counter()
        done_wall = time.monotonic()
        new_events = list(state.new_events)
        self.events.extend(new_events)
        self.state_events.extend(state_events)
        self.last_timestamp_s = frame.timestamp_s
        self.frames_processed += 1
        r = _opt(est.reaction_time_s)
        f = feats
        record = FrameRecord(
            frame_index=frame.index,
            timestamp_s=frame.timestamp_s,
            wall_time_s=time.time(),
            face_present=bool(face.face_present),
            num_faces=int(face.num_faces),
            detector_score=_opt(face.detector_score),
            presence_score=_opt(face.presence_score),
            efv_left=None if f is None else _opt(f.efv_left),
            efv_right=None if f is None else _opt(f.efv_right),
            efv=None if f is None else _opt(f.efv),
            mfv=None if f is None else _opt(f.mfv),
            h_f=None if f is None else _opt(f.h_f),
            yaw_deg=None if f is None else _opt(f.yaw_deg),
            pitch_deg=None if f is None else _opt(f.pitch_deg),
            roll_deg=None if f is None else _opt(f.roll_deg),
            perclos=_opt(state.perclos) if state.calibrated else None,
            eye_closed=state.eye_closed,
            blink_active=state.blink_active,
            yawn_active=state.yawn_active,
            long_closure_active=state.long_closure_active,
            looking_away=state.looking_away,
            calibrated=state.calibrated,
            reaction_time_s=r,
            reaction_confidence=_opt(est.confidence) or 0.0,
            unknown_reason=None if r is not None else (est.reason or "invalid_estimate"),
            unknown_detail=None if r is not None else (est.detail or est.reason or "non-finite estimate"),
            decode_ms=frame.decode_ms,
            face_ms=face_ms,
            features_ms=(t2 - t1) * 1000.0,
            estimate_ms=(t3 - t2) * 1000.0,
            latency_ms=(done_wall - frame.capture_wall_s) * 1000.0,
            image_name=frame.name,
            **{name: getattr(status, name) for name in STATUS_COLUMNS},
        )
        return PipelineItem(record, frame, face, feats, state, est, new_events, status, state_events)

    def driver_snapshot(self) -> DriverSnapshot | None:
        """The calibrated driver as a :class:`dms.state.snapshot.DriverSnapshot` (None while calibrating, or with
        an injected monitor that is not a ``DriverMonitor``)."""

        mon = self.monitor
        b = mon.baselines if isinstance(mon, DriverMonitor) else None
        if not isinstance(mon, DriverMonitor) or b is None:
            return None
        values = (b.open_level, b.mfv, b.h_f, mon.open_level, mon.closed_ratio)
        if not all(math.isfinite(v) for v in values) or b.open_level <= 0.0 or mon.open_level <= 0.0:
            return None  # not a calibration another process could use
        return DriverSnapshot(
            calibration_open_level=b.open_level,
            mfv_baseline=b.mfv,
            h_f_baseline=b.h_f,
            eye_open_level=mon.open_level,
            closed_ratio=mon.closed_ratio,
            neutral=mon.neutral,
            saved_at_wall_s=time.time(),
        )

    def restore_driver(self, snapshot: DriverSnapshot) -> bool:
        """Start from an earlier process's calibrated driver (before the first frame); False when the monitor
        cannot take it (an injected one that is not a ``DriverMonitor``)."""

        if not isinstance(self.monitor, DriverMonitor):
            return False
        self.monitor.restore_calibration(
            snapshot.baselines, snapshot.eye_open_level, snapshot.closed_ratio, snapshot.neutral
        )
        return True

    def finish(self) -> list[DriverEvent]:
        """Close open events at the end of the stream; returns the events completed now (idempotent)."""
        if self._finished:
            return []
        self._finished = True
        out = list(self.monitor.finish(self.last_timestamp_s))
        self.events.extend(out)
        self.finished_state_events = self.states.finish(out)
        self.state_events.extend(self.finished_state_events)
        return out

    def run(self, source: FrameSource) -> Iterator[PipelineItem]:
        """Process every frame the source delivers (the source is not closed here); a recorded source in batches
        of ``[pipeline] batch_frames`` (see ``will_batch``), items still yielded one frame at a time."""
        if not self.will_batch(source):
            for frame in source:
                yield self.process(frame)
            return
        frames = iter(source)
        while batch := list(itertools.islice(frames, self.batch_frames)):
            yield from self.process_batch(batch)


def open_pipeline_source(
    spec: str | Path | int | None,
    config: DmsConfig,
    *,
    live: bool = False,
    loop: bool = False,
    camera: int | None = None,
    capture_factory: CaptureFactory | None = None,
) -> FrameSource:
    """Open a source with the ``[source]`` options of ``config``."""
    s = config.source
    return open_source(
        spec,
        live=live,
        loop=loop,
        camera=camera,
        image_fps=s.image_fps,
        queue_size=s.queue_size,
        live_queue_size=s.live_queue_size,
        camera_max_failures=s.camera_max_failures,
        capture_factory=capture_factory,
    )


def iter_pipeline(
    spec: str | Path | int | None,
    config: DmsConfig | None = None,
    *,
    live: bool = False,
    loop: bool = False,
    camera: int | None = None,
    device: str | None = None,
    capture_factory: CaptureFactory | None = None,
    pipeline: DmsPipeline | None = None,
) -> Iterator[PipelineItem]:
    """Open ``spec`` and yield a :class:`PipelineItem` per processed frame; closes the source at the end.

    Events closed by the end of the stream are in ``pipeline.events`` after the generator finishes (pass
    your own ``pipeline`` to read them).
    """
    cfg = config if config is not None else load_config(None)
    pipe = pipeline if pipeline is not None else DmsPipeline(cfg, device=device)
    with open_pipeline_source(spec, cfg, live=live, loop=loop, camera=camera, capture_factory=capture_factory) as src:
        yield from pipe.run(src)
    pipe.finish()


def iter_records(
    spec: str | Path | int | None,
    config: DmsConfig | None = None,
    **kwargs: Any,
) -> Iterator[FrameRecord]:
    """Like :func:`iter_pipeline` but yields only the :class:`FrameRecord` of each frame."""
    for item in iter_pipeline(spec, config, **kwargs):
        yield item.record


__all__ = [
    "DmsError",
    "DmsPipeline",
    "PipelineItem",
    "iter_pipeline",
    "iter_records",
    "open_pipeline_source",
]
