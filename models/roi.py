"""The FaceMesh region of interest: a rotated square around the face, its crop with cv2.warpAffine and the
mapping of the network's landmarks back to frame pixels (MediaPipe's DetectionsToRects + RectTransformation
and LandmarkProjection).

All coordinates are continuous frame pixels ((0, 0) = top-left corner of the top-left pixel).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from models.errors import ModelError

CROP_SIZE = 192
ROI_SCALE = 1.5  # the square ROI is 1.5x the longer side of the face box
# FaceMesh points fixing the ROI rotation when tracking: outer corners of the image-left/right eye.
ROTATION_LANDMARKS = (33, 263)
# The farthest a crop may sample from the frame's origin, px: cv2.warpAffine's fixed-point coordinates overflow (and
# it crashes the process) from about 1e9 px; no real ROI comes near this.
MAX_CROP_COORD_PX = float(2**20)


@dataclass(frozen=True)
class Roi:
    cx: float  # centre, px
    cy: float
    size: float  # side of the square, px
    angle: float  # rotation, rad in [-pi, pi): the ROI's x axis is (cos, sin) in the frame (y down)

    def corners(self) -> np.ndarray:
        """(4, 2) corners: top-left, top-right, bottom-right, bottom-left of the ROI in frame pixels."""
        unit = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]) * self.size
        out: np.ndarray = unit @ _rotation(self.angle).T + (self.cx, self.cy)
        return out


def _rotation(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


def _normalize_radians(angle: float) -> float:
    return angle - 2.0 * math.pi * math.floor((angle + math.pi) / (2.0 * math.pi))


def _angle(p0: np.ndarray, p1: np.ndarray) -> float:
    """Rotation that makes the p0 -> p1 line horizontal (MediaPipe ComputeRotation with target angle 0)."""
    return _angle_xy(float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1]))


def _angle_xy(x0: float, y0: float, x1: float, y1: float) -> float:
    """:func:`_angle` of (x0, y0) -> (x1, y1)."""
    return _normalize_radians(-math.atan2(-(y1 - y0), x1 - x0))


def _box_roi(box: list[float], angle: float, scale: float) -> Roi:
    x0, y0, x1, y1 = box
    return Roi((x0 + x1) / 2.0, (y0 + y1) / 2.0, scale * max(x1 - x0, y1 - y0), angle)


def roi_from_box(box_xyxy: np.ndarray, p0: np.ndarray, p1: np.ndarray, scale: float = ROI_SCALE) -> Roi:
    """Square ROI centred on the box, side = scale * longer box side, rotated by the p0 -> p1 line."""
    return _box_roi([float(v) for v in box_xyxy], _angle(p0, p1), scale)


def roi_from_keypoints(box_xyxy: np.ndarray, keypoints: np.ndarray, scale: float = ROI_SCALE) -> Roi:
    """ROI of a BlazeFace detection: its box, rotated by the eye keypoints 0 -> 1."""
    return roi_from_box(box_xyxy, keypoints[0], keypoints[1], scale)


def roi_from_landmarks(landmarks: np.ndarray, scale: float = ROI_SCALE, box_xyxy: np.ndarray | None = None) -> Roi:
    """Tracking ROI for the next frame: axis-aligned bounds of the landmarks, rotated by points 33 -> 263.

    ``box_xyxy``: those bounds when the caller already has them (x0, y0, x1, y1 px of the landmarks' x, y)."""
    box = xy_bounds(landmarks) if box_xyxy is None else box_xyxy
    x0, y0 = landmarks[ROTATION_LANDMARKS[0]].tolist()[:2]
    x1, y1 = landmarks[ROTATION_LANDMARKS[1]].tolist()[:2]
    return _box_roi([float(v) for v in box], _angle_xy(x0, y0, x1, y1), scale)


def xy_bounds(points: np.ndarray) -> np.ndarray:
    """(4,) float64 x0, y0, x1, y1: the axis-aligned bounds of the (K >= 1, >= 2) points' x, y (NaN when one is
    NaN). Reduced along rows of their transpose: numpy's min over axis 0 of a (K, 3) array steps one row at a time
    (~20 us for 478 points), over a contiguous row it is vectorised (~3 us)."""
    xy_t = np.ascontiguousarray(points[:, :2].T)
    out = np.empty(4)
    np.min(xy_t, axis=1, out=out[:2])
    np.max(xy_t, axis=1, out=out[2:])
    return out


def crop_matrix(roi: Roi, out_size: int = CROP_SIZE) -> np.ndarray:
    """2x3 matrix mapping crop pixel indices to frame pixel indices (for cv2.WARP_INVERSE_MAP).

    Continuous crop point u maps to c + size * R (u / out - 1/2); OpenCV indexes pixel centres (+-0.5)."""
    a = _rotation(roi.angle) * (roi.size / out_size)
    b = np.array([roi.cx, roi.cy]) - 0.5 + a @ np.array([0.5, 0.5]) - a @ np.array([out_size / 2, out_size / 2])
    return np.concatenate([a, b[:, None]], axis=1)


def checked_crop_matrix(m: np.ndarray, out_size: int) -> np.ndarray:
    """``m`` (2x3, output pixel -> frame pixel) when every pixel of an out_size x out_size crop samples the frame
    within ``MAX_CROP_COORD_PX`` of its origin; ModelError otherwise (a non-finite or absurd ROI), so that OpenCV
    never sees a map that overflows its fixed-point coordinates."""
    a, b, c, d, e, f = (float(v) for v in np.asarray(m).reshape(6))
    s = float(out_size)
    reach = [abs(a * x + b * y + c) for x in (0.0, s) for y in (0.0, s)]
    reach += [abs(d * x + e * y + f) for x in (0.0, s) for y in (0.0, s)]
    if not all(r <= MAX_CROP_COORD_PX for r in reach):  # False for NaN too
        raise ModelError(f"cannot crop: the ROI's map {np.asarray(m).tolist()} samples beyond {MAX_CROP_COORD_PX:g} px")
    return m


def finite_roi(roi: Roi) -> Roi:
    """``roi`` when its centre, size and angle are finite numbers; ModelError otherwise."""
    if not all(math.isfinite(v) for v in (roi.cx, roi.cy, roi.size, roi.angle)):
        raise ModelError(f"cannot crop a non-finite ROI {roi}")
    return roi


def crop(frame_bgr: np.ndarray, roi: Roi, out_size: int = CROP_SIZE) -> np.ndarray:
    """The rotated ROI resampled (bilinear, black outside the frame) to out_size x out_size, RGB uint8.
    ModelError for a ROI that is not finite or samples beyond ``MAX_CROP_COORD_PX``."""
    patch = cv2.warpAffine(
        frame_bgr,
        checked_crop_matrix(crop_matrix(finite_roi(roi), out_size), out_size),
        (out_size, out_size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    return cv2.cvtColor(patch, cv2.COLOR_BGR2RGB)


def project_landmarks(raw: np.ndarray, roi: Roi, crop_size: int = CROP_SIZE) -> np.ndarray:
    """(K, 3) landmarks in crop pixels -> (K, 3) float64 frame pixels; z is scaled like x (size / crop_size).

    x, y: c + R k (u - crop_size / 2) with k = size / crop_size, as one 3x3 affine map (one matrix product)."""
    k = roi.size / crop_size
    c, s = math.cos(roi.angle) * k, math.sin(roi.angle) * k  # k R = [[c, -s], [s, c]]
    half = crop_size / 2.0
    m_t = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, k]])  # (k R | k)^T: row vectors times it
    out: np.ndarray = np.asarray(raw, dtype=np.float64).reshape(-1, 3) @ m_t
    out += (roi.cx - (c + -s) * half, roi.cy - (s + c) * half, 0.0)
    return out


def crop_matrix_mediapipe(roi: Roi, out_size: int = CROP_SIZE) -> np.ndarray:
    """2x3 matrix of MediaPipe's ImageToTensorCalculator (OpenCV converter) for cv2.WARP_INVERSE_MAP: the ROI's
    corners c +- size/2 (rotated) go to the output corners 0 and out_size, output pixel j samples the frame at
    c + R (j size / out_size - size / 2) in pixel-index coordinates (no half-pixel terms)."""
    a = _rotation(roi.angle) * (roi.size / out_size)
    b = np.array([roi.cx, roi.cy]) - a @ np.array([out_size / 2, out_size / 2])
    return np.concatenate([a, b[:, None]], axis=1)


def crop_mediapipe(frame_bgr: np.ndarray, roi: Roi, out_size: int = CROP_SIZE, replicate: bool = True) -> np.ndarray:
    """The ROI resampled as MediaPipe's face-landmark graph does (``crop_matrix_mediapipe``, bilinear, border
    replicated by default), RGB uint8. ModelError for a ROI that is not finite or samples beyond
    ``MAX_CROP_COORD_PX``."""
    patch = cv2.warpAffine(
        frame_bgr,
        checked_crop_matrix(crop_matrix_mediapipe(finite_roi(roi), out_size), out_size),
        (out_size, out_size),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE if replicate else cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
    return cv2.cvtColor(patch, cv2.COLOR_BGR2RGB)
