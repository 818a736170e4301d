"""Where the tests find their data, and the one rule for data a bare clone does not have.

- ``SAMPLES``: ``sample_videos/`` (shipped, CC BY 4.0 GRID clips: always present).
- ``TEST_DATA``: ``tests/data/`` (shipped, public-domain images; see its SOURCES.md).
- ``SHARED_DATA``: the research-only clips and labels of the workspace (``../shared/data`` beside the
  repository, or ``$HMVFAS_SHARED_DATA``). They are never redistributed, so a fresh clone does not have them:
  :func:`shared` returns a path there and skips the calling test, with a one-line reason, when it is missing.
  Call it inside the test (or fixture), never at import time, so collection never depends on it.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO / "sample_videos"
TEST_DATA = REPO / "tests" / "data"
SHARED_DATA = Path(os.environ.get("HMVFAS_SHARED_DATA") or REPO.parent / "shared" / "data")


def shared(*parts: str) -> Path:
    """``SHARED_DATA / parts``; skips the current test when it does not exist (a bare clone)."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"needs {Path(*parts)} from the research-only data set (not in the repository): {SHARED_DATA}")
    return path


def shared_available(*parts: str) -> bool:
    """Whether ``SHARED_DATA / parts`` exists (for ``skipif`` marks and parametrisation)."""
    return SHARED_DATA.joinpath(*parts).exists()


def face_images() -> list[Path]:
    """Still images with faces: the shipped astronaut, plus the dlib photos when the workspace has them."""
    extra = SHARED_DATA / "images" / "dlib_faces_train"
    return [TEST_DATA / "astronaut.png", *(sorted(extra.glob("*.jpg")) if extra.is_dir() else [])]


def face_clips() -> list[Path]:
    """Videos with a face in every frame: the shipped GRID clips, plus the research clips when present."""
    shipped = sorted(SAMPLES.glob("*.mpg"))
    videos = SHARED_DATA / "videos"
    research = sorted(p for p in videos.iterdir() if p.suffix in (".avi", ".mpg", ".mp4")) if videos.is_dir() else []
    return shipped + [p for p in research if p.name not in {s.name for s in shipped}]


def read_frames(path: Path, limit: int | None = None) -> list[np.ndarray]:
    """The decoded BGR frames of a video (the first ``limit`` when given), as OpenCV returns them."""
    cap = cv2.VideoCapture(str(path))
    frames: list[np.ndarray] = []
    while limit is None or len(frames) < limit:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    return frames
