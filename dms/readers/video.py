"""A video file through OpenCV's FFmpeg backend; timestamps from the container (``CAP_PROP_POS_MSEC``)."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from dms.errors import DmsError
from dms.readers.base import Reader, check_file
from dms.readers.capture import Capture, CaptureFactory, as_bgr

# A jump of the container clock longer than this many frame periods (and DAMAGE_GAP_MIN_S) between two decoded
# frames is damage that the decoder skipped (FFmpeg resynchronises after a corrupt stretch). Indeo "null frames"
# (a repeated frame stored as an empty chunk) also leave gaps, of 1-2 missing frames; the sample clips show
# at most 3 periods, damage 12 or more.
DAMAGE_GAP_PERIODS = 5.0
DAMAGE_GAP_MIN_S = 0.2


class VideoReader(Reader):
    """A video file through OpenCV's FFmpeg backend; timestamps from the container (CAP_PROP_POS_MSEC)."""

    def __init__(self, path: Path, factory: CaptureFactory, loop: bool) -> None:
        super().__init__()
        check_file(path)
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
                if last_s is not None:
                    self._check_gap(last_s, ts)
                last_s = ts
                n += 1
                yield offset_s + ts, decoded
            cap.release()
            self._cap = None
            self._check_truncation(last_s, n)
            if not self._loop or n == 0:
                return
            offset_s += (last_s if last_s is not None else 0.0) + period_s

    def _check_gap(self, prev_s: float, ts: float) -> None:
        """Count the frames lost in a gap of the container clock that is damage, not a null frame."""
        period = 1.0 / (self.fps or 30.0)
        gap = ts - prev_s
        if gap <= max(DAMAGE_GAP_PERIODS * period, DAMAGE_GAP_MIN_S):
            return
        lost = max(int(round(gap / period)) - 1, 1)
        self.frames_missing += lost
        self.warnings.append(
            f"{self.name}: {lost} frames missing between {prev_s:.2f} s and {ts:.2f} s "
            "(the stream is damaged there; decoding resumed after it)"
        )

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
