"""The OpenCV boundary of the readers: the capture protocol (so tests can inject a fake camera), the default
capture factory (FFmpeg for files, quiet while opening) and the conversion of decoded images to BGR uint8."""

from __future__ import annotations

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


def default_capture_factory(target: Any) -> Capture:
    with quiet_opencv():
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
