"""The OpenCV boundary of the readers: the capture protocol (so tests can inject a fake camera), the default
capture factory (FFmpeg for files, quiet while opening) and the conversion of decoded images to BGR uint8."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, Protocol

import cv2
import numpy as np


class Capture(Protocol):
    """The part of ``cv2.VideoCapture`` a source uses (so tests can inject a fake camera)."""

    def isOpened(self) -> bool: ...

    def read(self) -> tuple[bool, Any]: ...

    def get(self, prop_id: int) -> float: ...

    def release(self) -> None: ...


CaptureFactory = Callable[[Any], Capture]


@contextmanager
def quiet_opencv() -> Iterator[None]:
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


def needs_safe_name(path: str | os.PathLike[str]) -> bool:
    """True for a path OpenCV cannot be given as text: not valid UTF-8 (a surrogate-escaped name such as
    ``b'b\\xff.mpg'``), on which ``cv2.VideoCapture`` crashes the process (SIGSEGV)."""
    try:
        os.fspath(path).encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


@contextmanager
def opencv_path(path: str | os.PathLike[str]) -> Iterator[str]:
    """A name OpenCV can open for ``path``: the path itself, or for a non-UTF-8 name a symlink with an ASCII
    name (same suffix when it is ASCII) in a private temporary folder, removed on exit (an open capture keeps
    its file open, so the link may go as soon as the file is opened)."""
    if not needs_safe_name(path):
        yield os.fspath(path)
        return
    real = os.path.abspath(os.fsencode(path))
    suffix = os.path.splitext(real)[1]
    ext = suffix.decode("ascii") if suffix.isascii() and suffix.replace(b".", b"").isalnum() else ""
    with tempfile.TemporaryDirectory(prefix="hmvfas-open-") as tmp:
        link = os.path.join(tmp, "source" + ext)
        os.symlink(real, os.fsencode(link))
        yield link


def read_image(path: str | os.PathLike[str]) -> np.ndarray | None:
    """``cv2.imread(path, IMREAD_UNCHANGED)`` for any file name (read as bytes and decoded, so a non-UTF-8
    name cannot crash OpenCV); None when unreadable."""
    try:
        with open(os.fsencode(path), "rb") as fh:
            data = np.frombuffer(fh.read(), dtype=np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    return None if image is None else np.asarray(image)


def default_capture_factory(target: Any) -> Capture:
    with quiet_opencv():
        if isinstance(target, int):
            return cv2.VideoCapture(target)
        with opencv_path(target) as name:
            return cv2.VideoCapture(name, cv2.CAP_FFMPEG)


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
