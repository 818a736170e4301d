"""Per-frame driver features from one frame's landmarks (paper Appendix, Algorithm 1, plus head pose).

Pure functions of the landmarks of ONE frame; everything that needs time or a per-driver baseline lives
in :mod:`dms.state.temporal`.

- EFV (eye feature vector, the eye aspect ratio): ``(|p2-p6| + |p3-p5|) / (2 |p1-p4|)`` on the six eye
  points in dlib order (corner, two upper, corner, two lower). Dimensionless; about 0.25-0.35 for an
  open eye with FaceMesh.
- MFV (mouth feature vector): ``(|p12-p16| + |p13-p17| + |p14-p18|) / (3 |p11-p15|)`` on the eight
  inner-lip points ordered left corner, three upper L->R, right corner, three lower L->R
  (``models.types.INNER_MOUTH_IDX``), so every pair is a vertical opposite. Dimensionless; near 0 with
  the mouth closed, 0.5-1 in a yawn.
- Landmarks: 468 FaceMesh points or MediaPipe's 478 refined landmarks (the default face stage). With refinement
  the six points of each eye are points of the refined eye contours and the eight inner-lip points are refined
  lip points (every index is in ``models.iris.*_EYE_CONTOUR_TO_MESH`` / ``models.attention_mesh.LIPS_TO_MESH``),
  so EFV follows the eyelids and MFV the lips as the attention mesh sees them.
- H_F(X) (motion entropy), exactly as Algorithm 1: distances ``l_i`` of the points to their centroid,
  their mean ``mu`` and population standard deviation ``sigma``, intervals of width ``mu / sigma``,
  ``i_max = int(max(l) / (mu / sigma) + 1)``, ``q_i = n_i / N``, ``H = -sum q_i ln q_i`` (nats).
  Intervals are half-open, ``[(i-1) w, i w)``. Like the paper it works on pixel coordinates, so its level
  depends on the face size in pixels; the temporal stage compares it with the driver's own baseline.
- Head pose (yaw, pitch, roll, degrees, relative to the camera): MediaPipe's face geometry
  (:mod:`dms.face_geometry`: the canonical face fitted to the whole mesh under the perspective camera of
  ``[face] camera_fov_deg``), the face stage's ``FrameResult.face_transform``. Conventions (as the four-point
  :func:`head_pose_deg` it replaced, kept for comparison): yaw + = nose towards image right (the subject turns to
  their left), pitch + = nose up, roll + = eye line clockwise in the image; the subject's right eye (landmark 33)
  is the one at image left. A frontal, upright face at the principal point gives (0, 0, 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dms.face_geometry import Camera, face_geometry, pose_angles_deg
from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

# FaceMesh points used for the head-pose frame.
POSE_RIGHT_EYE_OUTER = 33  # subject's right eye, outer corner (image left)
POSE_LEFT_EYE_OUTER = 263  # subject's left eye, outer corner (image right)
POSE_FOREHEAD = 10
POSE_CHIN = 152

# Points fed to H_F(X): both eyes and the inner lips (the paper's p1..p6 / p11..p18 sets).
ENTROPY_IDX: tuple[int, ...] = RIGHT_EYE_IDX + LEFT_EYE_IDX + INNER_MOUTH_IDX


@dataclass(frozen=True)
class FrameFeatures:
    """Features of one frame. NaN marks a value the landmarks do not define (for example a zero-width eye)."""

    efv_left: float  # subject's left eye EFV (dimensionless)
    efv_right: float  # subject's right eye EFV (dimensionless)
    efv: float  # mean of both eyes (the NaN-free one when only one is defined)
    mfv: float  # inner-mouth MFV (dimensionless)
    h_f: float  # motion entropy H_F(X) of the eye + inner-lip points, nats
    yaw_deg: float  # + = nose towards image right
    pitch_deg: float  # + = nose up
    roll_deg: float  # + = eye line rotated clockwise in the image (x right, y down)
    interocular_px: float = math.nan  # outer eye corner distance, px (scale of the face)
    presence_score: float | None = None  # copied from the FrameResult
    pose_reason: str | None = None  # why yaw/pitch/roll are NaN (None when defined)

    @property
    def valid(self) -> bool:
        """True when the eye, mouth and pose values are all finite."""
        return all(math.isfinite(v) for v in (self.efv, self.mfv, self.h_f, self.yaw_deg, self.pitch_deg))


def _dist(a: np.ndarray, b: np.ndarray) -> float:
    return float(math.hypot(float(a[0] - b[0]), float(a[1] - b[1])))


def eye_feature_vector(eye: np.ndarray) -> float:
    """EFV of six (x, y) points p1..p6 in dlib order; NaN when the eye has zero width or is not finite."""
    p = np.asarray(eye, dtype=np.float64)
    if p.shape[0] != 6 or p.shape[1] < 2:
        raise ValueError(f"eye_feature_vector needs 6 points, got shape {p.shape}")
    width = _dist(p[0], p[3])
    if not math.isfinite(width) or width <= 0.0:
        return math.nan
    return (_dist(p[1], p[5]) + _dist(p[2], p[4])) / (2.0 * width)


def mouth_feature_vector(mouth: np.ndarray) -> float:
    """MFV of eight (x, y) points p11..p18 (left corner, upper L->R, right corner, lower L->R).

    NaN when the mouth has zero width or is not finite.
    """
    p = np.asarray(mouth, dtype=np.float64)
    if p.shape[0] != 8 or p.shape[1] < 2:
        raise ValueError(f"mouth_feature_vector needs 8 points, got shape {p.shape}")
    width = _dist(p[0], p[4])
    if not math.isfinite(width) or width <= 0.0:
        return math.nan
    return (_dist(p[1], p[5]) + _dist(p[2], p[6]) + _dist(p[3], p[7])) / (3.0 * width)


def motion_entropy(points: np.ndarray) -> float:
    """H_F(X) of Algorithm 1 in nats.

    Degenerate input has a defined result: fewer than two points, all points at one place (mu = 0) or all
    at the same distance from the centroid (sigma = 0) put every distance in one interval, so H_F = 0.
    Non-finite input gives NaN.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"motion_entropy needs (N, 2) points, got shape {p.shape}")
    n = p.shape[0]
    if n < 2:
        return 0.0
    xy = p[:, :2]
    if not np.isfinite(xy).all():
        return math.nan
    centroid = xy.mean(axis=0)
    dist = np.hypot(xy[:, 0] - centroid[0], xy[:, 1] - centroid[1])
    mu = float(dist.mean())
    sigma = float(np.sqrt(np.mean((dist - mu) ** 2)))
    # sigma relative to mu below ~1e-12 is round-off of equal distances: one interval.
    if mu <= 0.0 or sigma <= 1e-12 * mu:
        return 0.0
    width = mu / sigma
    i_max = int(float(dist.max()) / width + 1.0)
    bins = np.minimum((dist / width).astype(np.int64), i_max - 1)  # 0-based interval index, [(i-1)w, iw)
    counts = np.bincount(bins, minlength=i_max)
    q = counts[counts > 0] / n
    return float(-(q * np.log(q)).sum())


def head_pose_deg(landmarks: np.ndarray) -> tuple[float, float, float]:
    """The four-point estimate (before the face geometry; kept for comparison): (yaw, pitch, roll) in degrees from
    (468, 3) landmarks (x right, y down, z away from the camera, px).

    Face frame: ``ex`` = unit vector from the subject's right outer eye corner (33) to the left one (263),
    ``ey`` = forehead (10) -> chin (152) made orthogonal to ``ex``, ``ez = ex x ey``. The rotation
    R = [ex ey ez] is decomposed as R = Rz(roll) Ry(-yaw) Rx(-pitch) (standard axis rotations), so
    yaw + = nose towards image right, pitch + = nose up, roll + = eye line clockwise in the image.
    A frontal, upright face gives (0, 0, 0). NaN when the points are degenerate.
    """
    lm = np.asarray(landmarks, dtype=np.float64)
    ex = lm[POSE_LEFT_EYE_OUTER, :3] - lm[POSE_RIGHT_EYE_OUTER, :3]
    ey = lm[POSE_CHIN, :3] - lm[POSE_FOREHEAD, :3]
    nx = float(np.linalg.norm(ex))
    if not math.isfinite(nx) or nx <= 0.0:
        return math.nan, math.nan, math.nan
    ex = ex / nx
    ey = ey - float(ey @ ex) * ex
    ny = float(np.linalg.norm(ey))
    if not math.isfinite(ny) or ny <= 1e-9 * nx:
        return math.nan, math.nan, math.nan
    ey = ey / ny
    ez = np.cross(ex, ey)
    yaw = math.degrees(math.atan2(float(ex[2]), math.hypot(float(ex[0]), float(ex[1]))))
    pitch = math.degrees(-math.atan2(float(ey[2]), float(ez[2])))
    roll = math.degrees(math.atan2(float(ex[1]), float(ex[0])))
    return yaw, pitch, roll


def _mean_finite(a: float, b: float) -> float:
    if math.isfinite(a) and math.isfinite(b):
        return 0.5 * (a + b)
    if math.isfinite(a):
        return a
    return b


def transform_pose_deg(transform: np.ndarray | None) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in degrees of a 4x4 face transform (``FrameResult.face_transform``); NaN when undefined."""
    if transform is None:
        return math.nan, math.nan, math.nan
    t = np.asarray(transform, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        return math.nan, math.nan, math.nan
    norm = float(np.linalg.norm(t[:3, 0]))
    if not norm > 0.0:
        return math.nan, math.nan, math.nan
    y, p, r = pose_angles_deg(t[None, :3, :3] / norm)
    return float(y[0]), float(p[0]), float(r[0])


def virtual_frame(landmarks: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """For landmarks without a frame size: the landmarks moved into a square frame centred on the face and four
    times its larger extent (a face that fills a quarter of the frame height, at the principal point)."""
    xy = landmarks[:NUM_POSE_POINTS, :2]
    lo, hi = np.nanmin(xy, axis=0), np.nanmax(xy, axis=0)
    side = max(16, int(math.ceil(4.0 * float(np.nanmax(hi - lo))))) if np.isfinite(hi - lo).all() else 16
    moved = landmarks.copy()
    moved[:, :2] += 0.5 * side - 0.5 * (lo + hi)
    return moved, (side, side)


NUM_POSE_POINTS = 468


def geometry_pose(
    landmarks: np.ndarray, frame_wh: tuple[int, int] | None, camera: Camera | None = None
) -> tuple[float, float, float, str | None]:
    """(yaw, pitch, roll, reason) of one face from its landmarks (px) by the face geometry; without ``frame_wh``
    in a :func:`virtual_frame`."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] < NUM_POSE_POINTS or lm.shape[1] < 3:
        return math.nan, math.nan, math.nan, "no 3D landmarks"
    wh: tuple[int, int]
    if frame_wh is None:
        lm, wh = virtual_frame(lm[:, :3])
    else:
        wh = frame_wh
    g = face_geometry(lm[:, :3], wh, camera)
    return float(g.yaw_deg[0]), float(g.pitch_deg[0]), float(g.roll_deg[0]), g.reasons[0]


def features_from_landmarks(
    landmarks: np.ndarray,
    presence_score: float | None = None,
    frame_wh: tuple[int, int] | None = None,
    camera: Camera | None = None,
    transform: np.ndarray | None = None,
    pose_reason: str | None = None,
) -> FrameFeatures:
    """All per-frame features from (468 or 478, 2 or 3) landmarks in px (pose needs z; with 2 columns it is NaN).

    The head pose is that of ``transform`` (the face stage's fit) when given, else fitted here under ``camera`` in
    the frame ``frame_wh`` (or a :func:`virtual_frame`)."""
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.ndim != 2 or lm.shape[0] < 468 or lm.shape[1] < 2:
        raise ValueError(f"landmarks must be (468 or 478, 3), got shape {lm.shape}")
    efv_r = eye_feature_vector(lm[list(RIGHT_EYE_IDX), :2])
    efv_l = eye_feature_vector(lm[list(LEFT_EYE_IDX), :2])
    mfv = mouth_feature_vector(lm[list(INNER_MOUTH_IDX), :2])
    h_f = motion_entropy(lm[list(ENTROPY_IDX), :2])
    reason: str | None
    if transform is not None:
        yaw, pitch, roll = transform_pose_deg(transform)
        reason = pose_reason if pose_reason is not None or math.isfinite(yaw) else "no head-pose fit"
    elif lm.shape[1] >= 3:
        yaw, pitch, roll, reason = geometry_pose(lm, frame_wh, camera)
    else:
        yaw = pitch = roll = math.nan
        reason = "no 3D landmarks"
    iod = _dist(lm[POSE_RIGHT_EYE_OUTER], lm[POSE_LEFT_EYE_OUTER])
    return FrameFeatures(
        efv_left=efv_l,
        efv_right=efv_r,
        efv=_mean_finite(efv_l, efv_r),
        mfv=mfv,
        h_f=h_f,
        yaw_deg=yaw,
        pitch_deg=pitch,
        roll_deg=roll,
        interocular_px=iod,
        presence_score=presence_score,
        pose_reason=reason,
    )


def compute_frame_features(result: FrameResult) -> FrameFeatures | None:
    """Features of one face-stage result; None when there is no face (or no landmarks)."""
    if not result.face_present or result.landmarks is None:
        return None
    lm = np.asarray(result.landmarks)
    if lm.ndim != 2 or lm.shape[0] < 468 or lm.shape[1] < 2:
        return None
    return features_from_landmarks(
        lm, result.presence_score, result.frame_wh, transform=result.face_transform, pose_reason=result.pose_reason
    )
