"""dms.readers.camera: the capture clock, consecutive failed reads, release (a fake device)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.readers.camera import CameraReader


class _Cam:
    """A camera whose clock gives CAP_PROP_POS_MSEC from a list and fails where the list says None."""

    def __init__(self, ms: list[float | None]) -> None:
        self.ms = ms
        self.i = -1
        self.released = False

    def isOpened(self) -> bool:
        return True

    def read(self) -> tuple[bool, Any]:
        self.i += 1
        if self.i >= len(self.ms) or self.ms[self.i] is None:
            return False, None
        return True, np.zeros((4, 4, 3), np.uint8)

    def get(self, prop_id: int) -> float:
        if prop_id == cv2.CAP_PROP_POS_MSEC:
            return float(self.ms[self.i] or 0.0)
        return 30.0 if prop_id == cv2.CAP_PROP_FPS else 0.0

    def release(self) -> None:
        self.released = True


def test_camera_reader_clock_failures_and_stop() -> None:
    cam = _Cam([100.0, None, 133.0, 133.0, None, None])
    reader = CameraReader(2, lambda index: cam, max_failures=2)
    got = [t for t, _ in reader.frames()]
    assert got[:2] == [0.1, 0.133] and got[2] > 0.133  # a repeated clock value never goes backwards
    assert reader.name == "camera2" and reader.fps == 30.0
    assert reader.warnings == ["camera2: 2 consecutive failed reads; stopped"]
    reader.close()
    assert cam.released
    with pytest.raises(DmsError, match="cannot open camera 3"):
        CameraReader(3, lambda index: None, max_failures=1)  # type: ignore[arg-type,return-value]
