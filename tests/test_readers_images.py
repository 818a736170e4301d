"""dms.readers.images: a folder of images on its nominal clock; unreadable images are skipped, not fatal."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.readers.images import ImageFolderReader


def test_image_folder_reader_nominal_clock_and_skips(tmp_path: Path) -> None:
    for i in range(3):
        cv2.imwrite(str(tmp_path / f"{i}.png"), np.full((20, 30), 40 * i, np.uint8))  # greyscale -> BGR
    (tmp_path / "1b.png").write_bytes(b"broken")
    files = sorted(tmp_path.iterdir())  # 0, 1, 1b, 2
    reader = ImageFolderReader(tmp_path, files, image_fps=10.0, loop=False)
    got = list(reader.frames())
    assert [t for t, _ in got] == [0.0, 0.1, 0.3]  # the unreadable image still takes its slot
    assert [int(img[0, 0, 0]) for _, img in got] == [0, 40, 80] and got[0][1].shape == (20, 30, 3)
    assert reader.warnings == ["unreadable image skipped: 1b.png"]
    with pytest.raises(DmsError, match="image_fps"):
        ImageFolderReader(tmp_path, files, image_fps=0.0, loop=False)
