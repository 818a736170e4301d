"""Gaze direction of one frame: head pose plus the eye-in-head angle from the iris centres (pure functions).

Eye-in-head angle per eye: the iris centre's offset from the midpoint of the eye corners (FaceMesh 33/133 for the
subject's right eye, 362/263 for the left: the same indices in the 478-point attention mesh), in the eye's own
frame (x along the corner line, image left to right; y perpendicular, image down), divided by the eye width
(corner distance). An eyeball of radius r turned by theta moves the iris by r sin(theta), and the eye opening is
about 2.5 r wide, so ``theta = asin(gain * offset / width)`` with ``gain`` = ``[states] eye_gaze_gain`` (2.5).
With the face stage's head-pose fit (``FrameResult.metric_landmarks_cm``, the 478 landmarks brought into the
canonical face's frame by the inverse of the face transform, :mod:`dms.face_geometry`) the offsets are measured
there, on the frontalised eye (x = subject's left, read as image right; y up, read as image up), so a turned head
no longer foreshortens the eye and shifts the iris; without the fit, in the image.
Gaze = head pose + eye-in-head angle, in the head-pose conventions of :mod:`dms.features`: yaw + = towards image
right, pitch + = up. Without iris points the gaze is the head pose alone (``source = "head"``).
The absolute level does not matter much: the road direction is learnt per driver (:mod:`dms.state.attention`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from dms.features import FrameFeatures
from models.types import FrameResult

# eye corners (image-left corner first) of the subject's right eye (image left) and left eye (image right)
RIGHT_EYE_CORNERS = (33, 133)
LEFT_EYE_CORNERS = (362, 263)

GazeSource = Literal["iris", "head", "none"]


@dataclass(frozen=True)
class Gaze:
    """Gaze of one frame, degrees (NaN when unknown); ``eye_*`` the eye-in-head part (0 without iris points)."""

    yaw_deg: float
    pitch_deg: float
    eye_yaw_deg: float
    eye_pitch_deg: float
    source: GazeSource


NO_GAZE = Gaze(math.nan, math.nan, math.nan, math.nan, "none")


def eye_in_head_deg(corner_a: np.ndarray, corner_b: np.ndarray, iris: np.ndarray, gain: float) -> tuple[float, float]:
    """(yaw, pitch) of one eye in degrees from its two corners (image-left first) and the iris centre, px.

    NaN when the eye has no width or a point is not finite.
    """
    axis = np.asarray(corner_b[:2], dtype=np.float64) - np.asarray(corner_a[:2], dtype=np.float64)
    width = math.hypot(float(axis[0]), float(axis[1]))
    if not math.isfinite(width) or width <= 0.0:
        return math.nan, math.nan
    ux, uy = float(axis[0]) / width, float(axis[1]) / width
    cx = 0.5 * (float(corner_a[0]) + float(corner_b[0]))
    cy = 0.5 * (float(corner_a[1]) + float(corner_b[1]))
    dx, dy = float(iris[0]) - cx, float(iris[1]) - cy
    along = (dx * ux + dy * uy) / width  # + = towards image right
    across = (-dx * uy + dy * ux) / width  # + = image down
    if not (math.isfinite(along) and math.isfinite(across)):
        return math.nan, math.nan
    yaw = math.degrees(math.asin(min(1.0, max(-1.0, gain * along))))
    pitch = -math.degrees(math.asin(min(1.0, max(-1.0, gain * across))))
    return yaw, pitch


def gaze_of(
    landmarks: np.ndarray | None, iris_px: np.ndarray | None, head_yaw_deg: float, head_pitch_deg: float, gain: float
) -> Gaze:
    """Gaze from the landmarks, the (2, 2) iris centres (row 0 the subject's right eye) and the head pose."""
    if not (math.isfinite(head_yaw_deg) and math.isfinite(head_pitch_deg)):
        return NO_GAZE
    if landmarks is None or iris_px is None:
        return Gaze(head_yaw_deg, head_pitch_deg, 0.0, 0.0, "head")
    lm = np.asarray(landmarks)
    iris = np.asarray(iris_px, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] < 468 or iris.shape != (2, 2):
        return Gaze(head_yaw_deg, head_pitch_deg, 0.0, 0.0, "head")
    yaws: list[float] = []
    pitches: list[float] = []
    for (a, b), row in ((RIGHT_EYE_CORNERS, 0), (LEFT_EYE_CORNERS, 1)):
        y, p = eye_in_head_deg(lm[a], lm[b], iris[row], gain)
        if math.isfinite(y) and math.isfinite(p):
            yaws.append(y)
            pitches.append(p)
    if not yaws:
        return Gaze(head_yaw_deg, head_pitch_deg, 0.0, 0.0, "head")
    eye_yaw = sum(yaws) / len(yaws)
    eye_pitch = sum(pitches) / len(pitches)
    return Gaze(head_yaw_deg + eye_yaw, head_pitch_deg + eye_pitch, eye_yaw, eye_pitch, "iris")


IRIS_CENTRES = (468, 473)  # the refined convention's iris centres: subject's right eye, left eye


def frontal_eye_points(metric_cm: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
    """(landmarks (P, 2), iris centres (2, 2)) of the metric face in its canonical frame, as image-like
    coordinates (x right, y down: canonical (x, -y)); None without the 478 refined points."""
    if metric_cm is None:
        return None
    m = np.asarray(metric_cm, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] < 478 or m.shape[1] < 2:
        return None
    flat = np.stack([m[:, 0], -m[:, 1]], axis=1)
    return flat, flat[list(IRIS_CENTRES)]


def frame_gaze(face: FrameResult, features: FrameFeatures | None, gain: float) -> Gaze:
    """The gaze of one face-stage result with its features (unknown without a face or a head pose)."""
    if features is None or not face.face_present:
        return NO_GAZE
    frontal = frontal_eye_points(face.metric_landmarks_cm)
    if frontal is not None:
        return gaze_of(frontal[0], frontal[1], features.yaw_deg, features.pitch_deg, gain)
    return gaze_of(face.landmarks, face.iris_px, features.yaw_deg, features.pitch_deg, gain)
