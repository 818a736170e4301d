"""A camera device; timestamps from the capture clock when it gives one, else ``time.monotonic()``."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import cv2
import numpy as np

from dms.errors import DmsError
from dms.readers.base import Reader
from dms.readers.capture import Capture, CaptureFactory, as_bgr


class CameraReader(Reader):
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
