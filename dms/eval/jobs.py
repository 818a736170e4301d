"""Running the pipeline over the clips of an evaluation: in this process (``jobs=1``) or in N worker
processes (``spawn``, one face stage per worker, reset for every clip), with a progress bar over all frames
on a terminal. The traces come back in the order of the clips, so the results do not depend on ``jobs``."""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import queue
import signal
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from dms.config import DmsConfig
from dms.errors import DmsError
from dms.eval.blinks import ClipTrace, FrameProcessor, trace_clip
from dms.progress import Progress
from dms.state.temporal import TemporalConfig
from models.errors import ModelError
from models.types import FrameResult


class ProcessorFactory(Protocol):
    """Picklable maker of a FrameProcessor; called once per clip (in the process that runs the clip)."""

    def __call__(self) -> FrameProcessor: ...


_STAGES: dict[tuple[DmsConfig, str | None], Any] = {}


@dataclass(frozen=True)
class FaceStageFactory:
    """The project's face stage as configured (``[face]``, ``[pipeline] torch_threads``), built once per
    process and reset for every clip (a new clip is a new stream)."""

    config: DmsConfig
    device: str | None = None

    def __call__(self) -> FrameProcessor:
        # lazy: loads OpenCV (start-up time)
        from dms.pipeline import build_face_stage

        key = (self.config, self.device)
        stage = _STAGES.get(key)
        if stage is None:
            stage = _STAGES[key] = build_face_stage(self.config, self.device)
        stage.reset()

        def process(index: int, image: np.ndarray) -> FrameResult:
            result: FrameResult = stage.process(image)
            return result

        return process


_progress_queue: Any = None


def _worker_init(progress_queue: Any) -> None:
    global _progress_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _progress_queue = progress_queue


def _report_frames(n: int) -> None:
    if _progress_queue is not None:
        _progress_queue.put(n)


def _trace_job(video: str, factory: ProcessorFactory, temporal: TemporalConfig) -> ClipTrace:
    return trace_clip(Path(video), factory(), temporal, on_frames=_report_frames)


def _frame_count(path: Path) -> int:
    # lazy: loads OpenCV (start-up time)
    import cv2

    # lazy: loads OpenCV (start-up time)
    from dms.readers.capture import opencv_path

    with opencv_path(path) as name:
        cap = cv2.VideoCapture(name)
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    finally:
        cap.release()
    return max(0, n)


def run_traces(
    videos: list[Path],
    factory: ProcessorFactory,
    temporal: TemporalConfig,
    *,
    jobs: int = 1,
    progress: bool | None = None,
    on_trace: Callable[[int, ClipTrace], None] | None = None,
) -> list[ClipTrace]:
    """The trace of every video, in order. ``progress``: None = a bar when stderr is a terminal.
    A clip that fails raises its DmsError (the first failing clip in order)."""
    if jobs < 1:
        raise DmsError(f"--jobs must be >= 1, got {jobs}")
    total = sum(_frame_count(v) for v in videos) or None
    bar = Progress(f"eval {len(videos)} clip{'s' if len(videos) != 1 else ''}", total, enabled=progress)
    finished = False
    try:
        if jobs == 1 or len(videos) == 1:
            out = []
            for k, v in enumerate(videos):
                out.append(trace_clip(v, factory(), temporal, on_frames=bar.update))
                if on_trace is not None:
                    on_trace(k, out[-1])
        else:
            out = _run_pool(videos, factory, temporal, jobs, bar, on_trace)
        finished = True
        return out
    finally:
        bar.close(finished=finished)


def _run_pool(
    videos: list[Path],
    factory: ProcessorFactory,
    temporal: TemporalConfig,
    jobs: int,
    bar: Progress,
    on_trace: Callable[[int, ClipTrace], None] | None,
) -> list[ClipTrace]:
    ctx = multiprocessing.get_context("spawn")
    q = ctx.Queue()
    results: dict[int, ClipTrace] = {}
    errors: dict[int, BaseException] = {}
    with cf.ProcessPoolExecutor(
        max_workers=min(jobs, len(videos)), mp_context=ctx, initializer=_worker_init, initargs=(q,)
    ) as ex:
        futures = {ex.submit(_trace_job, str(v), factory, temporal): k for k, v in enumerate(videos)}
        pending = set(futures)
        try:
            while pending:
                done, pending = cf.wait(pending, timeout=0.2)
                _drain(q, bar)
                for fut in done:
                    k = futures[fut]
                    try:
                        results[k] = fut.result()
                    except BaseException as exc:  # a worker's DmsError, or a crashed worker
                        errors[k] = exc
                        continue
                    if on_trace is not None:
                        on_trace(k, results[k])
        except KeyboardInterrupt:
            for f in pending:
                f.cancel()
            raise
    _drain(q, bar)
    if errors:

        k = min(errors)
        err = errors[k]
        if isinstance(err, DmsError | ModelError):
            raise err
        raise DmsError(f"{videos[k].name}: worker failed: {type(err).__name__}: {err}") from err
    return [results[k] for k in range(len(videos))]


def _drain(q: Any, bar: Progress) -> None:
    while True:
        try:
            n = q.get_nowait()
        except queue.Empty:
            return
        bar.update(int(n))


__all__ = ["FaceStageFactory", "ProcessorFactory", "run_traces"]
