"""One run of the pipeline over one source: the loop shared by ``hmvfas dms`` and ``hmvfas vision``.

:func:`run_session` opens the source, runs :class:`~dms.pipeline.DmsPipeline` on every frame, hands each
:class:`~dms.pipeline.PipelineItem` to the optional output folder (``frames.csv``, ``events.json``,
``summary.json`` through :class:`~dms.outputs.RunWriter`) and to the hooks (the vision process publishes and
records through one), stops after the frame in progress when ``stop`` is set or ``max_frames`` is reached,
and at the end of the stream always calls ``pipeline.finish()``: events still open then (a closure or a yawn
running into the end of the clip) are written and given to the hooks' ``on_finish``. The result carries the
source's decoded and dropped frame counts, whatever way the run ended.

:func:`parse_source` is the one rule for the positional SOURCE of every command: a bare integer is a camera
index, anything else must be an existing file or folder (one-line :class:`~dms.errors.DmsError` otherwise).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from control.infra.provenance import Invocation
from dms.config import DmsConfig, load_config
from dms.errors import DmsError
from dms.outputs import RunWriter
from dms.pipeline import DmsPipeline, PipelineItem, face_stage_record, open_pipeline_source
from dms.progress import Progress
from dms.sources import CaptureFactory, FrameSource
from dms.state.temporal import DriverEvent


@dataclass(frozen=True)
class SourceSpec:
    """A parsed SOURCE: a camera index or a path (exactly one is set)."""

    path: Path | None = None
    camera: int | None = None

    @property
    def name(self) -> str:
        """What the outputs call the source: the path as given, or ``camera N``."""
        return f"camera {self.camera}" if self.camera is not None else str(self.path)

    @property
    def stem(self) -> str:
        """A folder name for the outputs: ``camera0``, the video's stem, or the image folder's name."""
        if self.camera is not None:
            return f"camera{self.camera}"
        assert self.path is not None
        return (self.path.stem if self.path.is_file() else self.path.name) or "source"


def parse_source(text: str | None, camera: int | None = None) -> SourceSpec:
    """The SOURCE rule of ``dms``, ``vision`` and ``run``: a bare integer (``0``) is a camera index, anything
    else an existing video file or folder. ``camera`` is the deprecated ``--camera N`` spelling."""
    if text is not None and camera is not None:
        raise DmsError("give either SOURCE or --camera N, not both")
    if camera is not None:
        text = str(camera)
    if text is None or text == "":
        raise DmsError("give a SOURCE: a video file, an image folder, a folder of videos or a camera index (0)")
    if text.isdecimal() and text.isascii():
        return SourceSpec(camera=int(text))
    path = Path(text).expanduser()
    if not path.exists():
        raise DmsError(f"no such file or directory: {path}")
    return SourceSpec(path=path)


class SessionHook(Protocol):
    """What a run session hands its items to besides the output folder (publishing, recording)."""

    def on_item(self, item: PipelineItem) -> None: ...

    def on_finish(self, events: list[DriverEvent]) -> None: ...


class StopFlag:
    """Set by a signal handler (SIGINT/SIGTERM) to stop a run after the frame in progress."""

    def __init__(self) -> None:
        self.reason: str | None = None

    def __bool__(self) -> bool:
        return self.reason is not None


# the value types of SessionOptions.info (it goes into summary.json as it is)
InfoValue = str | int | float | bool | None


@dataclass(frozen=True)
class SessionOptions:
    """How one session runs: the plain values (the objects it runs with, the pipeline, hooks, stop flag and
    capture factory, are :func:`run_session`'s own arguments).

    ``out_dir`` None writes no files. ``progress`` None shows a bar only when stderr is a terminal (never for
    live sources). ``info`` adds keys to the summary's source description. ``frames_format`` "csv" |
    "parquet" picks ``frames.csv`` or ``frames.parquet``; ``landmarks`` also writes ``landmarks.parquet``
    (see :mod:`dms.columnar`). ``max_frames``: stop after that many frames. ``invocation`` (command, config
    file, overrides) goes into the summary's ``provenance`` block (:mod:`dms.provenance`; default: ``dms``)."""

    out_dir: Path | None = None
    live: bool = False
    loop: bool = False
    device: str | None = None
    progress: bool | None = None
    max_frames: int | None = None
    info: Mapping[str, InfoValue] = field(default_factory=dict)
    frames_format: str = "csv"
    landmarks: bool = False
    invocation: Invocation | None = None


@dataclass(frozen=True)
class SessionResult:
    """How a session ended: counts, whether the source was exhausted, why it stopped otherwise."""

    frames_processed: int
    frames_decoded: int
    dropped_frames: int
    complete: bool  # the source ended by itself
    stopped_by: str | None  # SIGINT, SIGTERM, max_frames, an exception's name; None when complete
    events: list[DriverEvent] = field(default_factory=list)  # every event, incl. those closed by finish()
    # summary.json's document as written (None without an output folder); its keys: dms.outputs.RunWriter.summary
    summary: dict[str, Any] | None = None


def _open_writer(
    source: SourceSpec, src: FrameSource, pipe: DmsPipeline, cfg: DmsConfig, opts: SessionOptions
) -> RunWriter | None:
    """The output folder's writer (None without ``out_dir``), its summary describing the source and run."""
    if opts.out_dir is None:
        return None
    from dms.provenance import run_provenance  # lazy: loads torch (the model files' identities)

    described: dict[str, Any] = {
        "source": source.name,
        "source_kind": src.kind,
        "live": src.live,
        "loop": opts.loop,
        "source_fps": src.fps,
        "frame_count_hint": src.frame_count_hint,
        "device": pipe.device,
        "face_mode": cfg.pipeline.face_mode,
        "face_batch_frames": pipe.batch_frames if pipe.will_batch(src) else 1,
        "face_stage": face_stage_record(pipe.face_stage),
        **opts.info,
    }
    described["provenance"] = run_provenance(
        cfg,
        opts.invocation or Invocation("dms"),
        source=source.path,
        camera=source.camera,
        frame_count=src.frame_count_hint,
    )
    return RunWriter(
        Path(opts.out_dir),
        info=described,
        checkpoint_s=cfg.pipeline.checkpoint_s,
        frames_format=opts.frames_format,
        landmarks=opts.landmarks,
    )


def _write_item(writer: RunWriter | None, hooks: Sequence[SessionHook], item: PipelineItem) -> None:
    if writer is not None:
        writer.write(item.record, item.face)
        if item.events:
            writer.add_events(item.events)
        if item.state_events:
            writer.add_events(item.state_events)
    for hook in hooks:
        hook.on_item(item)


def _why_stopped(stop: StopFlag | None, pipe: DmsPipeline, src: FrameSource, opts: SessionOptions) -> str | None:
    """Why the loop over the frames ended (None: the source ended by itself, complete)."""
    if stop:
        return stop.reason or "stopped"
    if opts.max_frames is not None and pipe.frames_processed >= opts.max_frames:
        return "max_frames"
    if src.truncated:  # the file ended well before its announced duration: not complete
        return "source truncated"
    return None


def _finish(
    pipe: DmsPipeline,
    src: FrameSource,
    writer: RunWriter | None,
    hooks: Sequence[SessionHook],
    stopped_by: str | None,
    complete: bool,
) -> None:
    """The end of the stream: the events still open to the outputs and hooks, then the outputs closed
    (marked stopped, with the source's counts), even when finishing raised."""
    try:
        closed = pipe.finish()
        if writer is not None:
            writer.add_events(closed)
            writer.add_events(pipe.finished_state_events)
        for hook in hooks:
            hook.on_finish(closed)
    finally:
        if writer is not None:
            if stopped_by is not None:
                writer.mark_stopped(stopped_by)
            writer.extra = {
                "frames_decoded": src.frames_decoded,
                "dropped_frames": src.dropped_frames,
                "source_warnings": src.warnings,
                "source_truncated": src.truncated,
                "frames_missing": src.frames_missing,
            }
            writer.close(complete=complete)


def run_session(
    source: SourceSpec,
    config: DmsConfig | None = None,
    options: SessionOptions | None = None,
    *,
    pipeline: DmsPipeline | None = None,
    hooks: Sequence[SessionHook] = (),
    stop: StopFlag | None = None,
    capture_factory: CaptureFactory | None = None,
) -> SessionResult:
    """Run the pipeline over ``source`` until it ends, ``stop`` is set or ``options.max_frames`` frames are
    done (``options``: :class:`SessionOptions`, default: no output folder).

    ``pipeline`` None builds one from ``config`` on ``options.device``. A hook that raises ends the session
    (outputs closed and marked stopped by the exception's name) and the exception propagates.
    """
    opts = options if options is not None else SessionOptions()
    cfg = config if config is not None else load_config(None)
    src = open_pipeline_source(
        source.path, cfg, live=opts.live, loop=opts.loop, camera=source.camera, capture_factory=capture_factory
    )
    with src:
        if stop is not None:
            src.interrupt = lambda: bool(stop)  # ends a wait on a stalled camera at Ctrl-C
        pipe = pipeline if pipeline is not None else DmsPipeline(cfg, device=opts.device)
        writer = _open_writer(source, src, pipe, cfg, opts)
        show = (not src.live) if opts.progress is None else opts.progress
        bar = Progress(src.name, None if opts.loop else src.frame_count_hint, enabled=None if show else False)
        complete = False
        stopped_by: str | None = None
        try:
            for item in pipe.run(src):
                _write_item(writer, hooks, item)
                bar.update()
                if stop or (opts.max_frames is not None and pipe.frames_processed >= opts.max_frames):
                    break
            stopped_by = _why_stopped(stop, pipe, src, opts)
            complete = stopped_by is None
        except BaseException as exc:
            stopped_by = type(exc).__name__
            raise
        finally:
            bar.close(finished=complete)
            _finish(pipe, src, writer, hooks, stopped_by, complete)
        return SessionResult(
            frames_processed=pipe.frames_processed,
            frames_decoded=src.frames_decoded,
            dropped_frames=src.dropped_frames,
            complete=complete,
            stopped_by=stopped_by,
            events=list(pipe.events),
            summary=dict(writer.last_summary) if writer is not None else None,
        )
