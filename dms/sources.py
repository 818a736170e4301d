"""Frame sources: video files, image folders, camera devices and live replay of a file.

Every source yields :class:`Frame` objects from a decode thread through a bounded hand-over:

* recorded (``live=False``): the decode thread blocks when the consumer is behind, so every frame is delivered
  (back-pressure, nothing dropped);
* live (``live=True`` on a file or folder, and always for a camera): frames are released at their
  source timestamps in wall-clock time and the hand-over keeps only the newest ``live_queue_size`` frames.
  A frame replaced before the consumer took it is dropped and counted in :attr:`FrameSource.dropped_frames`
  (latest-frame semantics: a slow consumer never falls behind the camera).

Timestamps come from the source clock, never from a frame counter alone: the container's presentation
time (``CAP_PROP_POS_MSEC`` after each read) for files, so Indeo "null" (repeat) frames that FFmpeg drops
show up as gaps in ``timestamp_s``; the folder's nominal rate for images; the capture clock (or
``time.monotonic`` when the driver gives none) for cameras. ``Frame.index`` counts decoded frames (0-based,
dropped frames included), so the same frame has the same index in a recorded and a live run of one file.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

# FFmpeg's own log lines ("moov atom not found", decode errors of a truncated file) would break the
# one-line error contract; a source reports such problems itself. Only a default: the user's setting wins,
# and it takes effect only if OpenCV's FFmpeg backend was not initialised before this import.
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

import cv2
import numpy as np

from dms.errors import DmsError

VIDEO_EXTENSIONS: frozenset[str] = frozenset(
    {".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv", ".flv", ".ts", ".3gp", ".ogv"}
)
IMAGE_EXTENSIONS: frozenset[str] = frozenset(
    {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}
)


@dataclass(frozen=True)
class Frame:
    """One decoded frame."""

    index: int  # 0-based decoded-frame index (frames dropped in live mode still use up their index)
    timestamp_s: float  # s, source clock: container PTS (CAP_PROP_POS_MSEC) for files, camera clock
    image: np.ndarray  # H x W x 3 uint8 BGR
    capture_wall_s: float  # time.monotonic() when the frame was decoded / captured / released (live), s
    decode_ms: float = 0.0  # wall time the decode thread spent reading and converting this frame, ms


class Capture(Protocol):
    """The part of ``cv2.VideoCapture`` a source uses (so tests can inject a fake camera)."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, Any]: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


CaptureFactory = Callable[[Any], Capture]


@contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's WARN lines (e.g. "can't open camera by index") while a capture is opened."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None:
        yield
        return
    old = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        log.setLogLevel(old)


def _default_capture_factory(target: Any) -> Capture:
    with _quiet_opencv():
        if isinstance(target, int):
            return cv2.VideoCapture(target)
        return cv2.VideoCapture(str(target), cv2.CAP_FFMPEG)


def as_bgr(image: Any) -> np.ndarray | None:
    """Convert a decoded image to H x W x 3 uint8 BGR; None when it cannot be (empty, wrong shape)."""
    if image is None:
        return None
    arr = np.asarray(image)
    if arr.size == 0 or arr.ndim not in (2, 3):
        return None
    if arr.dtype != np.uint8:
        if arr.dtype == np.uint16:
            arr = (arr >> 8).astype(np.uint8)
        else:
            return None
    if arr.ndim == 2:
        return np.ascontiguousarray(cv2.cvtColor(arr, cv2.COLOR_GRAY2BGR))
    if arr.shape[2] == 1:
        return np.ascontiguousarray(cv2.cvtColor(arr[:, :, 0], cv2.COLOR_GRAY2BGR))
    if arr.shape[2] == 4:
        return np.ascontiguousarray(cv2.cvtColor(arr, cv2.COLOR_BGRA2BGR))
    if arr.shape[2] == 3:
        return np.ascontiguousarray(arr)
    return None


# --------------------------------------------------------------------------------------------- readers
# A reader is a plain iterator of (timestamp_s, image) run inside the decode thread.


class _Reader:
    name: str
    fps: float | None
    frame_count_hint: int | None

    def __init__(self) -> None:
        self.warnings: list[str] = []
        self.stop_event = threading.Event()  # set by FrameSource.close(); long internal loops check it

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the underlying device or file (called from the decode thread)."""


def _check_file(path: Path) -> None:
    if not path.exists():
        raise DmsError(f"no such file or directory: {path}")
    if path.is_file() and path.stat().st_size == 0:
        raise DmsError(f"empty file (0 bytes): {path}")
    if not os.access(path, os.R_OK):
        raise DmsError(f"cannot read {path}: permission denied")


class _VideoReader(_Reader):
    """A video file through OpenCV's FFmpeg backend; timestamps from the container (CAP_PROP_POS_MSEC)."""

    def __init__(self, path: Path, factory: CaptureFactory, loop: bool) -> None:
        super().__init__()
        _check_file(path)
        self.path = path
        self.name = path.name
        self._factory = factory
        self._loop = loop
        cap = self._open()
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        count = float(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0.0)
        self.fps = fps if math.isfinite(fps) and 0.5 < fps < 1000.0 else None
        self.frame_count_hint = int(count) if math.isfinite(count) and count > 0 else None
        # Decode the first frame now so a file OpenCV "opens" but cannot decode (a text file named .mp4,
        # a header-only file) fails at open time with one line, not later in a thread.
        ok, image = cap.read()
        first = as_bgr(image) if ok else None
        if first is None:
            cap.release()
            raise DmsError(f"cannot decode any frame from {path} (not a video, or truncated before frame 1)")
        self._cap: Capture | None = cap
        self._first: tuple[float, np.ndarray] | None = (self._pos_s(cap, None), first)

    def _open(self) -> Capture:
        try:
            cap = self._factory(self.path)
        except Exception as exc:
            raise DmsError(f"cannot open video {self.path}: {exc}") from exc
        if not cap.isOpened():
            raise DmsError(f"cannot open video {self.path} (not a video OpenCV/FFmpeg can read, or corrupt)")
        return cap

    def _pos_s(self, cap: Capture, prev_s: float | None) -> float:
        """Container timestamp of the frame just read, s; prev + 1/fps when the container gives none."""
        ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
        ts = ms / 1000.0 if math.isfinite(ms) else -1.0
        if prev_s is not None and ts <= prev_s:
            ts = prev_s + 1.0 / (self.fps or 30.0)
            if not self.warnings or not self.warnings[-1].startswith("non-increasing"):
                self.warnings.append(f"non-increasing container timestamp near {prev_s:.3f} s; extrapolated")
        return max(ts, 0.0)

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        offset_s = 0.0
        period_s = 1.0 / (self.fps or 30.0)
        while True:
            cap = self._cap if self._cap is not None else self._open()
            self._cap = cap
            last_s: float | None = None
            n = 0
            if self._first is not None:
                last_s, image = self._first
                self._first = None
                n += 1
                yield offset_s + last_s, image
            while True:
                ok, raw = cap.read()
                if not ok:
                    break
                decoded = as_bgr(raw)
                ts = self._pos_s(cap, last_s)
                if decoded is None:
                    self.warnings.append(f"undecodable frame at {ts:.3f} s skipped")
                    continue
                last_s = ts
                n += 1
                yield offset_s + ts, decoded
            cap.release()
            self._cap = None
            self._check_truncation(last_s, n)
            if not self._loop or n == 0:
                return
            offset_s += (last_s if last_s is not None else 0.0) + period_s

    truncated: bool = False

    def _check_truncation(self, last_s: float | None, n: int) -> None:
        if self.fps is None or self.frame_count_hint is None or last_s is None:
            return
        expected_s = self.frame_count_hint / self.fps
        # Indeo null frames shorten the decoded count, not the time span, so compare times, not counts.
        if last_s + 2.0 / self.fps < 0.9 * expected_s:
            self.truncated = True
            msg = (
                f"{self.name}: decoding stopped at {last_s:.2f} s of {expected_s:.2f} s "
                f"({n} frames decoded); the file looks truncated"
            )
            if msg not in self.warnings:
                self.warnings.append(msg)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class _ImageFolderReader(_Reader):
    """Sorted images of a folder; timestamp = index / image_fps (a folder carries no clock)."""

    def __init__(self, path: Path, files: list[Path], image_fps: float, loop: bool) -> None:
        super().__init__()
        if not (math.isfinite(image_fps) and image_fps > 0):
            raise DmsError(f"image_fps must be a positive number, got {image_fps}")
        self.name = path.name or str(path)
        self.files = files
        self.fps = float(image_fps)
        self.frame_count_hint = len(files)
        self._loop = loop

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        fps = float(self.fps or 30.0)
        k = 0
        while True:
            yielded = 0
            for f in self.files:
                image = as_bgr(cv2.imread(str(f), cv2.IMREAD_UNCHANGED))
                if image is None:
                    self.warnings.append(f"unreadable image skipped: {f.name}")
                    k += 1
                    continue
                yielded += 1
                yield k / fps, image
                k += 1
            if not self._loop or yielded == 0:
                return


class _CameraReader(_Reader):
    """A camera device; timestamps from the capture clock when it gives one, else time.monotonic()."""

    def __init__(self, index: int, factory: CaptureFactory, max_failures: int) -> None:
        super().__init__()
        self.name = f"camera{index}"
        try:
            cap = factory(index)
        except Exception as exc:
            raise DmsError(f"cannot open camera {index}: {exc}") from exc
        if cap is None or not cap.isOpened():
            raise DmsError(f"cannot open camera {index} (no such device, or it is busy)")
        self._cap: Capture | None = cap
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and 0.5 < fps < 1000.0 else None
        self.frame_count_hint = None
        self._max_failures = max(1, max_failures)

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        cap = self._cap
        assert cap is not None
        t0 = time.monotonic()
        last_s: float | None = None
        failures = 0
        while True:
            ok, raw = cap.read()
            image = as_bgr(raw) if ok else None
            if self.stop_event.is_set():
                return
            if image is None:
                failures += 1
                if failures >= self._max_failures:
                    self.warnings.append(f"{self.name}: {failures} consecutive failed reads; stopped")
                    return
                continue
            failures = 0
            ms = float(cap.get(cv2.CAP_PROP_POS_MSEC) or 0.0)
            ts = ms / 1000.0 if math.isfinite(ms) and ms > 0 else time.monotonic() - t0
            if last_s is not None and ts <= last_s:
                ts = max(time.monotonic() - t0, last_s + 1e-6)
            last_s = ts
            yield ts, image

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --------------------------------------------------------------------------------------------- hand-over


class _Handover:
    """Bounded hand-over between the decode thread and the consumer.

    ``drop_oldest`` False: ``put`` blocks while full (recorded mode). True: ``put`` never blocks; the oldest
    unconsumed frame is discarded and counted (live mode).
    """

    def __init__(self, maxsize: int, drop_oldest: bool) -> None:
        self._items: deque[Any] = deque()
        self._maxsize = max(1, maxsize)
        self._drop_oldest = drop_oldest
        self._cond = threading.Condition()
        self.dropped = 0
        self.closed = False

    def put(self, item: Any, *, droppable: bool = True) -> bool:
        """Add an item; False when the hand-over was closed by the consumer."""
        with self._cond:
            while len(self._items) >= self._maxsize and not self.closed:
                if self._drop_oldest and droppable:
                    self._items.popleft()
                    self.dropped += 1
                    break
                self._cond.wait(0.1)
            if self.closed:
                return False
            self._items.append(item)
            self._cond.notify_all()
            return True

    def put_final(self, item: Any) -> None:
        """Append an end marker (never dropped, never blocks)."""
        with self._cond:
            self._items.append(item)
            self._cond.notify_all()

    def get(self, interrupt: Callable[[], bool] | None = None) -> Any:
        """The oldest item; ``_END`` early when ``interrupt()`` turns true while waiting."""
        with self._cond:
            while not self._items:
                if interrupt is not None and interrupt():
                    return _END
                self._cond.wait(0.1)
            item = self._items.popleft()
            self._cond.notify_all()
            return item

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._items.clear()
            self._cond.notify_all()


_END = object()


class _Failure:
    def __init__(self, exc: BaseException) -> None:
        self.exc = exc


# --------------------------------------------------------------------------------------------- source


class FrameSource:
    """A started-on-first-use stream of :class:`Frame`; iterate it, then close it (or use ``with``).

    Attributes: ``name`` (file, folder or camera name), ``kind`` ("video", "images" or "camera"), ``live``,
    ``fps`` (nominal frames per second or None), ``frame_count_hint`` (frames the container/folder claims, or
    None), ``dropped_frames`` (frames replaced before the consumer took them; 0 in recorded mode),
    ``warnings`` (one-line notes: truncated file, unreadable images, ...), ``frames_delivered``.
    """

    def __init__(
        self,
        reader: _Reader,
        *,
        kind: str,
        live: bool,
        queue_size: int,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        pace: bool = True,
    ) -> None:
        self._reader = reader
        self.kind = kind
        self.live = live
        self.name = reader.name
        self.fps = reader.fps
        self.frame_count_hint = reader.frame_count_hint
        self._clock = clock
        self._sleep = sleep
        self._pace = pace
        self._handover = _Handover(queue_size, drop_oldest=live)
        self._thread: threading.Thread | None = None
        self._stop = reader.stop_event
        self._finished = False
        self.frames_decoded = 0
        self.frames_delivered = 0
        # Polled (every 0.1 s) while waiting for a frame: when it returns True the iteration ends, so a
        # stalled camera cannot keep a stop request (Ctrl-C) waiting.
        self.interrupt: Callable[[], bool] | None = None

    @property
    def dropped_frames(self) -> int:
        return self._handover.dropped

    @property
    def warnings(self) -> list[str]:
        return list(self._reader.warnings)

    @property
    def truncated(self) -> bool:
        """True when a video file ended well before the duration its header announced."""
        return bool(getattr(self._reader, "truncated", False))

    # -- decode thread
    def _run(self) -> None:
        try:
            start_wall: float | None = None
            start_ts = 0.0
            frames = self._reader.frames()
            index = -1
            while True:
                t_read = time.perf_counter()
                item = next(frames, None)
                decode_ms = (time.perf_counter() - t_read) * 1000.0
                if item is None or self._stop.is_set():
                    break
                index += 1
                ts, image = item
                if self._pace:
                    if start_wall is None:
                        start_wall, start_ts = self._clock(), ts
                    due = start_wall + (ts - start_ts)
                    while not self._stop.is_set():
                        wait = due - self._clock()
                        if wait <= 0:
                            break
                        self._sleep(min(wait, 0.05))
                    if self._stop.is_set():
                        break
                self.frames_decoded = index + 1
                wall = time.monotonic()
                frame = Frame(
                    index=index, timestamp_s=float(ts), image=image, capture_wall_s=wall, decode_ms=decode_ms
                )
                if not self._handover.put(frame):
                    break
        except DmsError as exc:
            self._handover.put_final(_Failure(exc))
            return
        except Exception as exc:
            self._handover.put_final(_Failure(DmsError(f"{self.name}: decoding failed: {exc}")))
            return
        finally:
            self._reader.close()
        self._handover.put_final(_END)

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"decode-{self.name}", daemon=True)
            self._thread.start()

    def __iter__(self) -> Iterator[Frame]:
        return self

    def __next__(self) -> Frame:
        if self._finished:
            raise StopIteration
        self._start()
        item = self._handover.get(self.interrupt)
        if item is _END:
            self._finished = True
            raise StopIteration
        if isinstance(item, _Failure):
            self._finished = True
            raise item.exc
        self.frames_delivered += 1
        frame: Frame = item
        return frame

    def close(self) -> None:
        """Stop the decode thread and release the file or device (idempotent)."""
        self._stop.set()
        self._handover.close()
        self._finished = True
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        else:
            self._reader.close()

    def __enter__(self) -> FrameSource:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def list_videos(folder: Path) -> list[Path]:
    """Video files directly inside ``folder`` (by extension), sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside ``folder`` (by extension), sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS)


def open_source(
    spec: str | Path | int | None,
    *,
    live: bool = False,
    loop: bool = False,
    camera: int | None = None,
    image_fps: float = 30.0,
    queue_size: int = 4,
    live_queue_size: int = 1,
    capture_factory: CaptureFactory | None = None,
    camera_max_failures: int = 30,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
) -> FrameSource:
    """Open a frame source.

    ``spec``: a video file, a folder of images, or a camera index (int). ``camera`` (an index) overrides
    ``spec``. ``live`` replays a file or folder at its timestamps in wall-clock time with latest-frame
    semantics (cameras are always live, paced by the device). ``loop`` restarts a file or folder at its end
    with timestamps that keep increasing. ``image_fps``: the nominal rate of an image folder, frames/s.
    ``queue_size``: frames buffered ahead in recorded mode; ``live_queue_size``: newest frames kept in live
    mode. ``capture_factory(target)`` builds the capture object (``cv2.VideoCapture`` by default; tests inject
    a fake camera). Raises :class:`DmsError` (one line) for every unusable input.
    """
    factory = capture_factory or _default_capture_factory
    if camera is not None or isinstance(spec, int):
        index = camera if camera is not None else int(spec)  # type: ignore[arg-type]
        if index < 0:
            raise DmsError(f"camera index must be >= 0, got {index}")
        cam = _CameraReader(index, factory, camera_max_failures)
        # The device paces itself; latest-frame hand-over so a slow consumer never lags.
        return FrameSource(cam, kind="camera", live=True, queue_size=live_queue_size, pace=False)
    if spec is None or str(spec) == "":
        raise DmsError("no source given (a video file, a folder of images, or --camera N)")
    path = Path(spec).expanduser()
    if not path.exists():
        raise DmsError(f"no such file or directory: {path}")
    reader: _Reader
    if path.is_dir():
        images = list_images(path)
        if not images:
            if list_videos(path):
                raise DmsError(f"{path} is a folder of videos: use batch mode (hmvfas dms FOLDER --jobs N)")
            raise DmsError(f"no videos or images in directory {path}")
        reader = _ImageFolderReader(path, images, image_fps, loop)
        kind = "images"
    else:
        reader = _VideoReader(path, factory, loop)
        kind = "video"
    return FrameSource(
        reader,
        kind=kind,
        live=live,
        queue_size=live_queue_size if live else queue_size,
        clock=clock,
        sleep=sleep,
        pace=live,
    )
