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

import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from dms.errors import DmsError
from dms.readers.base import Reader
from dms.readers.camera import CameraReader
from dms.readers.capture import Capture, CaptureFactory, as_bgr, default_capture_factory
from dms.readers.images import ImageFolderReader
from dms.readers.video import VideoReader

__all__ = [
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "Capture",
    "CaptureFactory",
    "Frame",
    "FrameSource",
    "as_bgr",
    "list_images",
    "list_videos",
    "open_source",
]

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
    name: str | None = None  # the image's file name (image folders), None for videos and cameras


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
        reader: Reader,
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
        return self._reader.truncated

    @property
    def frames_missing(self) -> int:
        """Frames lost in the gaps of a damaged video stream (decoding resumed after each gap)."""
        return self._reader.frames_missing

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
                    index=index,
                    timestamp_s=float(ts),
                    image=image,
                    capture_wall_s=wall,
                    decode_ms=decode_ms,
                    name=self._reader.current_name,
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


def natural_key(text: str) -> tuple[tuple[int, int | str], ...]:
    """Sort key that orders digit runs by value: ``f2`` before ``f10`` (case-insensitive otherwise)."""
    return tuple((0, int(part)) if part.isdigit() else (1, part.lower()) for part in re.split(r"(\d+)", text) if part)


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside ``folder`` (by extension), in natural order of their names."""
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS]
    return sorted(files, key=lambda p: natural_key(p.name))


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
    factory = capture_factory or default_capture_factory
    if camera is not None or isinstance(spec, int):
        index = camera if camera is not None else int(spec)  # type: ignore[arg-type]
        if index < 0:
            raise DmsError(f"camera index must be >= 0, got {index}")
        cam = CameraReader(index, factory, camera_max_failures)
        # The device paces itself; latest-frame hand-over so a slow consumer never lags.
        return FrameSource(cam, kind="camera", live=True, queue_size=live_queue_size, pace=False)
    if spec is None or str(spec) == "":
        raise DmsError("no source given (a video file, a folder of images, or --camera N)")
    path = Path(spec).expanduser()
    if not path.exists():
        raise DmsError(f"no such file or directory: {path}")
    reader: Reader
    if path.is_dir():
        images = list_images(path)
        if not images:
            if list_videos(path):
                raise DmsError(f"{path} is a folder of videos: use batch mode (hmvfas dms FOLDER --jobs N)")
            raise DmsError(f"no videos or images in directory {path}")
        reader = ImageFolderReader(path, images, image_fps, loop)
        kind = "images"
    else:
        reader = VideoReader(path, factory, loop)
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
