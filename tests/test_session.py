"""dms.session.run_session: the one run loop of ``hmvfas dms`` and ``hmvfas vision`` (no networks needed here:
the face stage is a stand-in; the temporal monitor and the estimator are the real ones)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.config import load_config
from dms.features import FrameFeatures
from dms.gaze import Gaze
from dms.pipeline import DmsPipeline, PipelineItem
from dms.session import SessionOptions, SourceSpec, StopFlag, run_session
from dms.state.temporal import DriverEvent, DriverMonitor, TemporalState
from models.types import FrameResult


def OUT(folder: Path) -> SessionOptions:
    """Outputs into ``folder``, no progress bar."""
    return SessionOptions(out_dir=folder, progress=False)


N_FRAMES = 12
OPEN_AT_END = DriverEvent("long_closure", onset_s=0.2, offset_s=0.48, duration_s=0.28, onset_frame=5, peak=0.9)


class _NoFace:
    def process(self, frame_bgr: np.ndarray) -> FrameResult:
        return FrameResult.no_face("stand-in face stage")

    def reset(self) -> None:
        pass


class _MonitorWithOpenEvent:
    """The real monitor, plus one event that is still open when the stream ends (closed by finish())."""

    def __init__(self) -> None:
        self.inner = DriverMonitor(load_config(None).temporal)
        self.finished = 0

    def update(
        self,
        timestamp_s: float,
        features: FrameFeatures | None,
        frame_index: int | None = None,
        gaze: Gaze | None = None,
    ) -> TemporalState:
        return self.inner.update(timestamp_s, features, frame_index, gaze)

    def finish(self, timestamp_s: float | None = None) -> list[DriverEvent]:
        self.finished += 1
        return [OPEN_AT_END, *self.inner.finish(timestamp_s)]


class _Collect:
    def __init__(self, stop_after: int | None = None, stop: StopFlag | None = None) -> None:
        self.items: list[PipelineItem] = []
        self.finish_events: list[DriverEvent] | None = None
        self.stop_after, self.stop = stop_after, stop

    def on_item(self, item: PipelineItem) -> None:
        self.items.append(item)
        if self.stop is not None and len(self.items) == self.stop_after:
            self.stop.reason = "SIGTERM"

    def on_finish(self, events: list[DriverEvent]) -> None:
        self.finish_events = events


@pytest.fixture(scope="module")
def clip(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("clip") / "grey.avi"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (64, 48))
    for i in range(N_FRAMES):
        w.write(np.full((48, 64, 3), 10 * i, np.uint8))
    w.release()
    return path


def _pipeline() -> tuple[DmsPipeline, _MonitorWithOpenEvent]:
    monitor = _MonitorWithOpenEvent()
    return DmsPipeline(load_config(None), face_stage=_NoFace(), monitor=monitor, device="cpu"), monitor


def test_outputs_and_hooks_get_the_events_closed_at_the_end(clip: Path, tmp_path: Path) -> None:
    pipe, monitor = _pipeline()
    hook = _Collect()
    result = run_session(SourceSpec(path=clip), None, OUT(tmp_path), pipeline=pipe, hooks=[hook])
    assert result.complete and result.stopped_by is None and monitor.finished == 1
    assert (result.frames_processed, result.frames_decoded, result.dropped_frames) == (N_FRAMES, N_FRAMES, 0)
    assert [i.record.frame_index for i in hook.items] == list(range(N_FRAMES))
    assert hook.finish_events == [OPEN_AT_END] and OPEN_AT_END in result.events
    events = json.loads((tmp_path / "events.json").read_text())
    assert [(e["kind"], e["onset_frame"]) for e in events] == [("long_closure", 5)]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary == result.summary
    assert summary["frames_decoded"] == N_FRAMES and summary["dropped_frames"] == 0 and summary["complete"]


def test_without_an_output_folder_the_counts_and_events_still_come_back(clip: Path, tmp_path: Path) -> None:
    """The vision process's case: nothing written, everything published through the hook."""
    pipe, _ = _pipeline()
    hook = _Collect()
    result = run_session(
        SourceSpec(path=clip), None, SessionOptions(progress=False, max_frames=5), pipeline=pipe, hooks=[hook]
    )
    assert result.summary is None and not list(tmp_path.iterdir())
    assert (result.frames_processed, result.complete, result.stopped_by) == (5, False, "max_frames")
    assert result.frames_decoded >= 5 and hook.finish_events == [OPEN_AT_END]


def test_a_stop_request_ends_after_the_frame_in_progress(clip: Path, tmp_path: Path) -> None:
    pipe, _ = _pipeline()
    stop = StopFlag()
    hook = _Collect(stop_after=4, stop=stop)
    result = run_session(
        SourceSpec(path=clip), None, SessionOptions(out_dir=tmp_path), pipeline=pipe, hooks=[hook], stop=stop
    )
    assert (result.frames_processed, result.stopped_by, result.complete) == (4, "SIGTERM", False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False and summary["stopped_by"] == "SIGTERM" and summary["frames_processed"] == 4
    assert hook.finish_events == [OPEN_AT_END]


def test_a_failing_hook_ends_the_session_and_keeps_the_outputs(clip: Path, tmp_path: Path) -> None:
    class _Boom(_Collect):
        def on_item(self, item: PipelineItem) -> None:
            if item.record.frame_index == 2:
                raise RuntimeError("publisher gone")

    pipe, _ = _pipeline()
    with pytest.raises(RuntimeError, match="publisher gone"):
        run_session(SourceSpec(path=clip), None, OUT(tmp_path), pipeline=pipe, hooks=[_Boom()])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stopped_by"] == "RuntimeError" and summary["frames_processed"] == 3
    assert json.loads((tmp_path / "events.json").read_text())[0]["kind"] == "long_closure"
