"""dms.readers.capture: decoded images to H x W x 3 uint8 BGR, or None."""

from __future__ import annotations

import numpy as np
import pytest

from dms.readers.capture import as_bgr


@pytest.mark.parametrize(
    ("image", "expected"),
    [
        (np.full((2, 3), 7, np.uint8), (2, 3, 3)),
        (np.full((2, 3, 4), 7, np.uint8), (2, 3, 3)),
        (np.full((2, 3), 7 << 8, np.uint16), (2, 3, 3)),
        (np.zeros((2, 3, 2), np.uint8), None),
        (np.zeros((2, 3), np.float32), None),
        (np.zeros((0, 3), np.uint8), None),
    ],
)
def test_as_bgr(image: np.ndarray, expected: tuple[int, int, int] | None) -> None:
    out = as_bgr(image)
    if expected is None:
        assert out is None
    else:
        assert out is not None and out.shape == expected and out.dtype == np.uint8 and int(out[0, 0, 0]) == 7
