"""A folder of images in natural order (``f2`` before ``f10``); timestamp = index / image_fps (a folder carries no
clock); each frame carries its file name. An unreadable image is skipped (its slot on the clock stays empty) with
one warning per file on stderr (the ``dms.readers.images`` logger) and in the source's warnings (summary.json),
however often ``--loop`` passes over it."""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from dms.errors import DmsError
from dms.readers.base import Reader
from dms.readers.capture import as_bgr, read_image

log = logging.getLogger(__name__)


class ImageFolderReader(Reader):
    """The images of a folder in the given order; timestamp = index / image_fps (a folder carries no clock)."""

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
        warned: set[Path] = set()
        while True:
            yielded = 0
            for f in self.files:
                image = as_bgr(read_image(f))
                if image is None:
                    if f not in warned:
                        warned.add(f)
                        self.warnings.append(f"unreadable image skipped: {f.name}")
                        log.warning("unreadable image skipped: %s", f)
                    k += 1
                    continue
                yielded += 1
                self.current_name = f.name
                yield k / fps, image
                k += 1
            if not self._loop or yielded == 0:
                return
