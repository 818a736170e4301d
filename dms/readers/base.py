"""The reader interface: a plain iterator of ``(timestamp_s, image)`` run inside a source's decode thread."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dms.errors import DmsError


class Reader:
    """Base of the readers: ``name``, nominal ``fps`` and ``frame_count_hint`` (None when unknown), one-line
    ``warnings``, ``truncated`` (a video that ended well before its announced duration), ``frames_missing``
    (frames lost in gaps of a damaged stream that decoding resumed after) and ``stop_event``."""

    name: str
    fps: float | None
    frame_count_hint: int | None
    truncated: bool = False
    frames_missing: int = 0

    def __init__(self) -> None:
        self.warnings: list[str] = []
        # the file name of the frame just yielded (image folders), read by the decode thread after each yield
        self.current_name: str | None = None
        self.stop_event = threading.Event()  # set by FrameSource.close(); long internal loops check it

    def frames(self) -> Iterator[tuple[float, np.ndarray]]:
        raise NotImplementedError

    def close(self) -> None:
        """Release the underlying device or file (called from the decode thread)."""


def check_file(path: Path) -> None:
    """One-line DmsError for a missing, empty or unreadable file."""
    if not path.exists():
        raise DmsError(f"no such file or directory: {path}")
    if path.is_file() and path.stat().st_size == 0:
        raise DmsError(f"empty file (0 bytes): {path}")
    if not os.access(path, os.R_OK):
        raise DmsError(f"cannot read {path}: permission denied")
