"""Helpers for the eval tests (no tests here): synthetic videos whose frames say what the face does, and a
picklable fake face stage that reads it back, so the eval chain runs end to end without the networks.

A synthetic frame's blue channel is bright (200) while the eyes are closed, its red channel bright while the
mouth is wide open; the fake face stage turns that into landmarks with closed eyes / an open mouth.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from dms.eval.blinks import FrameProcessor
from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

FPS = 30.0


def write_video(
    path: Path, frames: int, closed: set[int], mouth_open: set[int], size: tuple[int, int] = (64, 48)
) -> Path:
    """An MJPG .avi of ``frames`` frames at 30 fps; the frames in ``closed`` / ``mouth_open`` are marked."""
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (w, h))
    assert writer.isOpened()
    for i in range(frames):
        img = np.full((h, w, 3), 30, np.uint8)
        if i in closed:
            img[..., 0] = 200
        if i in mouth_open:
            img[..., 2] = 200
        writer.write(img)
    writer.release()
    return path


_BASE = np.random.default_rng(0).normal(0, 1, (468, 3)) * 40 + 200


def scripted_landmarks(eyes_closed: bool, mouth_open: bool, eye_height: float | None = None) -> np.ndarray:
    """Landmarks with both eyes open (EFV 0.6) or closed (0.13), or ``eye_height`` px; mouth open or shut."""
    lm = _BASE.copy()
    for idx, cx in ((RIGHT_EYE_IDX, 150.0), (LEFT_EYE_IDX, 250.0)):
        eh = eye_height if eye_height is not None else (2.0 if eyes_closed else 9.0)
        pts = [
            (cx - 15, 100),
            (cx - 5, 100 - eh),
            (cx + 5, 100 - eh),
            (cx + 15, 100),
            (cx + 5, 100 + eh),
            (cx - 5, 100 + eh),
        ]
        lm[list(idx), :2] = pts
    mh = 15.0 if mouth_open else 2.0  # MFV = 2 mh / 40: 0.75 open, 0.1 shut
    mouth = [(180, 300), (190, 300 - mh), (200, 300 - mh), (210, 300 - mh), (220, 300)]
    mouth += [(190, 300 + mh), (200, 300 + mh), (210, 300 + mh)]
    lm[list(INNER_MOUTH_IDX), :2] = mouth  # left corner, upper L->R, right corner, lower L->R
    return lm


@dataclass(frozen=True)
class FakeFace:
    """A ProcessorFactory: landmarks from the synthetic frame's marks, or (``from_content``, for real clips) an
    eye height that scrambles the frame's mean grey, so the events depend on every decoded frame."""

    from_content: bool = False

    def __call__(self) -> FrameProcessor:
        from_content = self.from_content

        def process(index: int, image: np.ndarray) -> FrameResult:
            if from_content:
                eh = 2.0 + 7.0 * ((float(image.mean()) * 37.0) % 1.0)
                lm = scripted_landmarks(False, False, eye_height=eh)
                return FrameResult(face_present=True, num_faces=1, landmarks=lm)
            b, r = float(image[..., 0].mean()), float(image[..., 2].mean())
            lm = scripted_landmarks(b > 115, r > 115)
            return FrameResult(face_present=True, num_faces=1, landmarks=lm)

        return process
