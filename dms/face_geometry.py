"""Face geometry as MediaPipe computes it: the canonical face fitted to the landmarks under a perspective camera.

Pure numpy, vectorised over a batch of faces, written from the definitions of MediaPipe's geometry pipeline
(``mediapipe/modules/face_geometry``: a perspective camera frustum, screen-to-metric landmark conversion and a
weighted orthogonal Procrustes solve with scale); the data (canonical face model, landmark weights, camera) is
MediaPipe's, carried in ``dms/face_geometry.json`` (Apache-2.0, ``dms/NOTICE.face_geometry``).

Camera (:class:`Camera`): a pinhole with its principal point at the frame centre and a vertical field of view
(MediaPipe's 63 degrees by default, ``[face] camera_fov_deg``) or a focal length in pixels
(``[face] camera_focal_px``); the frustum at the near plane (``near`` = 1) is ``2 near tan(fov / 2)`` high and
``width / height`` times that wide.

Pipeline (per face, MediaPipe's five steps): landmarks in px (x right, y down, z = FaceMesh's relative depth in
the units of x, negative towards the camera) are normalised by the frame size and projected onto the near plane
(y up); a first scale ``s1`` is the Procrustes scale of the canonical basis onto these projected points (z
negated: metric space is right-handed, the face looks along +z); the depth becomes
``(z - mean z + near) / s1`` and x, y are unprojected (``x z / near``); a second scale ``s2`` from those points;
the final metric landmarks use ``s1 s2``, and the last Procrustes solve gives the pose. Procrustes: minimise
``sum_i w_i |s R a_i + t - b_i|^2`` over a rotation R (det +1), a scale s and a translation t, with the weighted
centroids, the SVD of the weighted cross-covariance and the reflection fix (Umeyama / Akca).

Outputs (:class:`FaceGeometry`): the 4x4 pose transform (canonical face model -> camera space, cm, as
FaceLandmarker's ``facial_transformation_matrixes``: camera x right, y up, z towards the viewer, the face at
negative z), yaw/pitch/roll in the conventions of :func:`dms.features.head_pose_deg` (yaw + = nose towards image
right, pitch + = nose up, roll + = eye line clockwise in the image; the subject's right eye, landmark 33, is the one
at image left), and the metric face (all landmarks, cm, in the canonical model's frame: x = subject's left, y up,
z out of the face).

Bad input never raises: a face whose landmarks are not finite, collapse to a point, lie mostly outside the frame
or give a degenerate fit has NaN angles and matrix and a ``reason``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from models.types import FrameResult

DATA_PATH = Path(__file__).resolve().parent / "face_geometry.json"
NUM_MESH = 468  # the geometry works on the 468 mesh points; further points (irises) follow the same transform
DEFAULT_FOV_DEG = 63.0  # MediaPipe's face-geometry camera (vertical field of view)
NEAR = 1.0  # MediaPipe's near plane (the results do not depend on it)
TOO_COMPACT = 1e-3  # MediaPipe's limit: largest distance from the mean in normalised coordinates
MAX_OUTSIDE_WEIGHT = 0.5  # a face with more than this share of the basis weight outside the frame is not fitted
_EPS = 1e-9
MIN_CONDITIONING = 1e-3  # a fit whose target is closer to a line than this (singular value ratio) is degenerate

# camera space (y up, z towards the viewer) <-> image-like axes (y down, z away from the camera)
_FLIP = np.array([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class GeometryModel:
    """MediaPipe's canonical face (cm) and its Procrustes basis (landmark ids with their weights), with the
    constants of the solve: the basis centred on its weighted centroid and weighted, its centroid and spread."""

    canonical_cm: np.ndarray  # (468, 3)
    basis_ids: np.ndarray  # (K,) int
    basis_weights: np.ndarray  # (K,) float, normalised to sum 1
    src_mean: np.ndarray  # (3,) weighted centroid of the basis
    src_cw: np.ndarray  # (K, 3) w_k (a_k - mean)
    src_spread: float  # sum_k w_k |a_k - mean|^2


@lru_cache(maxsize=1)
def geometry_model() -> GeometryModel:
    """The model of ``dms/face_geometry.json`` (read once)."""
    data = json.loads(DATA_PATH.read_text(encoding="utf-8"))
    canonical = np.asarray(data["canonical_vertices_cm"], dtype=np.float64)
    basis = data["procrustes_landmark_basis"]
    ids = np.asarray([int(i) for i, _ in basis], dtype=np.int64)
    weights = np.asarray([float(w) for _, w in basis], dtype=np.float64)
    weights = weights / weights.sum()  # MediaPipe's sum to 1.055; the solve depends on their ratios only
    src = canonical[ids]
    mean = weights @ src
    centred = src - mean
    cw = weights[:, None] * centred
    spread = float((cw * centred).sum())
    for arr in (canonical, ids, weights, mean, cw):
        arr.setflags(write=False)
    return GeometryModel(canonical, ids, weights, mean, cw, spread)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera at the frame centre: ``focal_px`` > 0 sets the focal length, else ``vertical_fov_deg``."""

    vertical_fov_deg: float = DEFAULT_FOV_DEG
    focal_px: float = 0.0

    def height_at_near(self, frame_h: np.ndarray) -> np.ndarray:
        """Frustum height at the near plane for frames ``frame_h`` px high."""
        h = np.asarray(frame_h, dtype=np.float64)
        if self.focal_px > 0.0:
            return NEAR * h / self.focal_px  # 2 near tan(fov / 2) with tan(fov / 2) = (h / 2) / f
        return np.full_like(h, 2.0 * NEAR * math.tan(0.5 * math.radians(self.vertical_fov_deg)))

    def focal_length_px(self, frame_h: float) -> float:
        """Focal length in px for a frame ``frame_h`` px high."""
        return float(NEAR * frame_h / self.height_at_near(np.asarray([frame_h]))[0])


@dataclass(frozen=True)
class FaceGeometry:
    """Geometry of a batch of N faces (NaN rows where ``reasons[i]`` says why)."""

    transform: np.ndarray  # (N, 4, 4): canonical face (cm) -> camera space (cm), [s R | t]
    yaw_deg: np.ndarray  # (N,)
    pitch_deg: np.ndarray
    roll_deg: np.ndarray
    metric_cm: np.ndarray  # (N, P, 3) the landmarks in the canonical model's frame, cm
    reasons: tuple[str | None, ...]


def _cross_cov(dst: np.ndarray, model: GeometryModel) -> np.ndarray:
    """sum_k w_k b_k (a_k - a_mean)^T for targets ``dst`` (N, K, 3): (N, 3, 3)."""
    cov: np.ndarray = np.swapaxes(dst, 1, 2) @ model.src_cw
    return cov


def procrustes_scale(dst: np.ndarray, model: GeometryModel) -> np.ndarray:
    """The scale s of the weighted orthogonal Procrustes fit of the basis onto ``dst`` (N, K, 3), without R:
    s = trace(E S) / spread, S the singular values of the cross-covariance, E the reflection fix."""
    cov = _cross_cov(dst, model)
    sv = np.linalg.svd(cov, compute_uv=False)
    sign = np.where(np.linalg.det(cov) < 0.0, -1.0, 1.0)
    scale: np.ndarray = (sv[:, 0] + sv[:, 1] + sign * sv[:, 2]) / model.src_spread
    return scale


def procrustes(
    dst: np.ndarray, model: GeometryModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted orthogonal Procrustes of the basis onto ``dst`` (N, K, 3): minimise sum_k w_k |s R a_k + t - b_k|^2
    over R (det +1), s, t. Returns (s (N,), R (N, 3, 3), t (N, 3), second / largest singular value of the
    cross-covariance (N,): near 0 when the target is a line or a point, so R is not determined; a flat target
    still determines it, the third axis by orthogonality)."""
    cov = _cross_cov(dst, model)
    u, sv, vt = np.linalg.svd(cov)
    sign = np.where(np.linalg.det(cov) < 0.0, -1.0, 1.0)
    u[:, :, 2] *= sign[:, None]
    rot = u @ vt
    scale = (sv[:, 0] + sv[:, 1] + sign * sv[:, 2]) / model.src_spread
    dst_mean = np.einsum("k,nkc->nc", model.basis_weights, dst)
    trans = dst_mean - scale[:, None] * (rot @ model.src_mean)
    return scale, rot, trans, sv[:, 1] / sv[:, 0]


_FLIP_Y = np.array([1.0, -1.0, 1.0])
_FLIP_Z = np.array([1.0, 1.0, -1.0])


def _unproject(near_pts: np.ndarray, depth_offset: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Near-plane points -> metric camera space (right-handed, face at negative z) for a canonical-to-runtime
    ``scale``: depth ``(z - offset + near) / scale``, then x, y times depth / near."""
    depth = (near_pts[..., 2] - depth_offset[:, None] + NEAR) / scale[:, None]
    out = near_pts.copy()
    out[..., 2] = NEAR
    out *= (depth / NEAR)[..., None]
    out *= _FLIP_Z
    return out


def _input_reasons(lm: np.ndarray, frame_wh: np.ndarray, model: GeometryModel) -> list[str | None]:
    """Why each face cannot be fitted (None when it can): frame size, finiteness, MediaPipe's compactness limit
    (here on the extent: all 468 points within ``TOO_COMPACT`` of the frame size), the basis mostly outside."""
    n = lm.shape[0]
    size_ok = np.asarray((frame_wh >= 1.0).all(axis=1) & (frame_wh < math.inf).all(axis=1))
    pts = lm[:, :NUM_MESH, :2]
    finite = np.asarray(np.isfinite(pts.sum(axis=(1, 2)) + lm[:, :NUM_MESH, 2].sum(axis=1)))
    if size_ok.all() and finite.all():  # the common case: no division by a bad size, no NaN compared
        extent = ((pts.max(axis=1) - pts.min(axis=1)) / frame_wh).max(axis=1)
        b = lm[:, model.basis_ids, :2]
        outside = ((b < 0.0) | (b > frame_wh[:, None, :])).any(axis=2) @ model.basis_weights
        if (extent > TOO_COMPACT).all() and (outside <= MAX_OUTSIDE_WEIGHT).all():
            return [None] * n
    reasons: list[str | None] = []
    for i in range(n):
        if not size_ok[i]:
            reasons.append("invalid frame size")
        elif not finite[i]:
            reasons.append("landmarks not finite")
        else:
            wh = frame_wh[i]
            ext = float(((pts[i].max(axis=0) - pts[i].min(axis=0)) / wh).max())
            b = lm[i, model.basis_ids, :2]
            out = float(((b < 0.0) | (b > wh)).any(axis=1) @ model.basis_weights)
            if not ext > TOO_COMPACT:
                reasons.append("landmarks too compact")
            elif out > MAX_OUTSIDE_WEIGHT:
                reasons.append("face mostly outside the frame")
            else:
                reasons.append(None)
    return reasons


def pose_angles_deg(rotation: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(yaw, pitch, roll) in degrees of camera-space rotations (N, 3, 3) (canonical face -> camera).

    The rotation is taken to image-like axes (x right, y down, z away: ``F R F`` with F = diag(1, -1, -1)),
    whose columns are the face's ex (subject's right eye -> left eye), ey (forehead -> chin) and ez (into the
    face); decomposed as Rz(roll) Ry(-yaw) Rx(-pitch) like :func:`dms.features.head_pose_deg`."""
    r = rotation * _FLIP[None, :, None] * _FLIP[None, None, :]
    ex, ey, ez = r[:, :, 0], r[:, :, 1], r[:, :, 2]
    yaw = np.degrees(np.arctan2(ex[:, 2], np.hypot(ex[:, 0], ex[:, 1])))
    pitch = np.degrees(-np.arctan2(ey[:, 2], ez[:, 2]))
    roll = np.degrees(np.arctan2(ex[:, 1], ex[:, 0]))
    return yaw, pitch, roll


def rotation_from_angles(yaw_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Camera-space rotation (3, 3) of a head at (yaw, pitch, roll) in the conventions above (the inverse of
    :func:`pose_angles_deg`)."""
    y, p, r = (math.radians(a) for a in (-yaw_deg, -pitch_deg, roll_deg))
    rz = np.array([[math.cos(r), -math.sin(r), 0.0], [math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[math.cos(y), 0.0, math.sin(y)], [0.0, 1.0, 0.0], [-math.sin(y), 0.0, math.cos(y)]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(p), -math.sin(p)], [0.0, math.sin(p), math.cos(p)]])
    img = rz @ ry @ rx
    out: np.ndarray = img * _FLIP[:, None] * _FLIP[None, :]
    return out


def face_geometry(
    landmarks_px: np.ndarray, frame_wh: np.ndarray | tuple[int, int], camera: Camera | None = None
) -> FaceGeometry:
    """The geometry of N faces: ``landmarks_px`` (N, P >= 468, 3) or one face (P, 3), px; ``frame_wh`` (N, 2) or
    one (w, h) for all. Never raises on bad values: those faces are NaN with a reason."""
    cam = camera or Camera()
    model = geometry_model()
    lm = np.asarray(landmarks_px, dtype=np.float64)
    if lm.ndim == 2:
        lm = lm[None]
    n = lm.shape[0] if lm.ndim == 3 else 1
    wh = np.asarray(frame_wh, dtype=np.float64).reshape(-1, 2)
    if wh.shape[0] == 1 and n > 1:
        wh = np.repeat(wh, n, axis=0)
    if lm.ndim != 3 or lm.shape[1] < NUM_MESH or lm.shape[2] < 3 or wh.shape[0] != n:
        return _nan_geometry(n, 0, (f"landmarks must be (N, >= {NUM_MESH}, 3), got {lm.shape}",) * n)
    lm = lm[:, :, :3]
    reasons = _input_reasons(lm, wh, model)
    if all(r is None for r in reasons):
        with np.errstate(all="ignore"):
            transform, metric, good = _fit(lm, wh, cam, model)
        if good.all():
            yaw, pitch, roll = pose_angles_deg(transform[:, :3, :3] / _col_norm(transform))
            return FaceGeometry(transform, yaw, pitch, roll, metric, tuple(reasons))
    out = _nan_geometry(n, lm.shape[1], tuple(reasons))
    idx = np.flatnonzero([r is None for r in reasons])
    if idx.size:
        with np.errstate(all="ignore"):
            t, m, good = _fit(lm[idx], wh[idx], cam, model)
        rs = list(reasons)
        for j, i in enumerate(idx):
            if good[j]:
                out.transform[i], out.metric_cm[i] = t[j], m[j]
            else:
                rs[i] = "degenerate landmarks"
        gi = idx[good]
        if gi.size:
            y, pt, r = pose_angles_deg(t[good, :3, :3] / _col_norm(t[good]))
            out.yaw_deg[gi], out.pitch_deg[gi], out.roll_deg[gi] = y, pt, r
        out = FaceGeometry(out.transform, out.yaw_deg, out.pitch_deg, out.roll_deg, out.metric_cm, tuple(rs))
    return out


def _nan_geometry(n: int, p: int, reasons: tuple[str | None, ...]) -> FaceGeometry:
    nan = np.full(n, math.nan)
    return FaceGeometry(
        np.full((n, 4, 4), math.nan), nan, nan.copy(), nan.copy(), np.full((n, p, 3), math.nan), reasons
    )


def _col_norm(t: np.ndarray) -> np.ndarray:
    norms: np.ndarray = np.linalg.norm(t[:, :3, 0], axis=1)[:, None, None]
    return norms


def _fit(
    lm: np.ndarray, wh: np.ndarray, cam: Camera, model: GeometryModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MediaPipe's steps for fittable faces: (transforms (M, 4, 4), metric landmarks (M, P, 3), fit ok (M,))."""
    ids = model.basis_ids
    k = cam.height_at_near(wh[:, 1]) / wh[:, 1]
    centre = np.zeros((lm.shape[0], 1, 3))
    centre[:, 0, :2] = 0.5 * wh
    kk = k[:, None, None] * _FLIP_Y
    depth_offset = lm[:, :NUM_MESH, 2].mean(axis=1) * k
    basis = (lm[:, ids] - centre) * kk  # near-plane coordinates of the basis (MediaPipe's ProjectXY)
    s1 = procrustes_scale(basis * _FLIP_Z, model)  # first pass on the near plane itself (handedness changed)
    s2 = procrustes_scale(_unproject(basis, depth_offset, s1), model)
    total = s1 * s2
    scale, rot, trans, conditioning = procrustes(_unproject(basis, depth_offset, total), model)
    metric_cam = _unproject((lm - centre) * kk, depth_offset, total)
    m = lm.shape[0]
    transform = np.zeros((m, 4, 4))
    transform[:, :3, :3] = scale[:, None, None] * rot
    transform[:, :3, 3] = trans
    transform[:, 3, 3] = 1.0
    # the landmarks in the canonical frame: (s R)^-1 (b - t) = R^T (b - t) / s
    metric = (metric_cam - trans[:, None, :]) @ (rot / scale[:, None, None])
    good = (s1 > _EPS) & (s2 > _EPS) & (scale > _EPS) & (conditioning > MIN_CONDITIONING)
    good &= np.isfinite(transform).all(axis=(1, 2))
    good &= np.isfinite(metric[:, :NUM_MESH].sum(axis=(1, 2)))
    return transform, metric, good


def project_face(
    rotation: np.ndarray,
    translation_cm: np.ndarray | tuple[float, float, float],
    frame_wh: tuple[int, int],
    camera: Camera | None = None,
    points_cm: np.ndarray | None = None,
) -> np.ndarray:
    """Landmarks px (P, 3) of ``points_cm`` (default: the canonical face) placed by a camera-space ``rotation`` and
    ``translation_cm`` (z < 0: in front of the camera) and imaged by ``camera``: x, y by the pinhole, z as FaceMesh
    gives it (the depth relative to the face's mean depth, in px at that depth, negative towards the camera)."""
    cam = camera or Camera()
    pts = geometry_model().canonical_cm if points_cm is None else np.asarray(points_cm, dtype=np.float64)
    world = pts @ np.asarray(rotation, dtype=np.float64).T + np.asarray(translation_cm, dtype=np.float64)
    depth = -world[:, 2]
    w, h = frame_wh
    f = cam.focal_length_px(float(h))
    mean_depth = float(depth[:NUM_MESH].mean())
    out = np.empty_like(world)
    out[:, 0] = 0.5 * w + f * world[:, 0] / depth
    out[:, 1] = 0.5 * h - f * world[:, 1] / depth
    out[:, 2] = (depth - mean_depth) * f / mean_depth
    return out


def with_geometry(results: Sequence[FrameResult], camera: Camera | None = None) -> list[FrameResult]:
    """The face-stage results with their head-pose fit (``face_transform``, ``metric_landmarks_cm``,
    ``pose_reason``): one vectorised fit over the faces with landmarks and a frame size that have none yet."""
    out = list(results)
    todo = [
        i
        for i, r in enumerate(out)
        if r.face_present and r.landmarks is not None and r.frame_wh is not None and r.face_transform is None
    ]
    by_shape: dict[int, list[int]] = {}
    for i in todo:
        lm = out[i].landmarks
        assert lm is not None
        by_shape.setdefault(lm.shape[0] if lm.ndim == 2 and lm.shape[1] >= 3 else -1, []).append(i)
    for rows, idx in by_shape.items():
        if rows < NUM_MESH:
            for i in idx:
                out[i] = replace(out[i], pose_reason=f"landmarks must be (>= {NUM_MESH}, 3)")
            continue
        lms = np.stack([np.asarray(out[i].landmarks, dtype=np.float64)[:, :3] for i in idx])
        wh = np.array([out[i].frame_wh for i in idx], dtype=np.float64)
        geo = face_geometry(lms, wh, camera)
        for j, i in enumerate(idx):
            fitted = geo.reasons[j] is None
            out[i] = replace(
                out[i],
                face_transform=geo.transform[j],
                metric_landmarks_cm=geo.metric_cm[j] if fitted else None,
                pose_reason=geo.reasons[j],
            )
    return out


NOSE_TIP = 4  # FaceMesh landmark at the tip of the nose


def pose_axes_px(transform: np.ndarray | None, landmarks_px: np.ndarray) -> np.ndarray | None:
    """(4, 2) px for drawing the head's axes: the nose tip, then the image vectors of the canonical x (subject's
    left), y (up) and z (out of the face) axes, each one interocular distance long at full length (shorter as the
    axis turns towards the camera; weak perspective, so no camera is needed). None without a finite pose."""
    if transform is None:
        return None
    t = np.asarray(transform, dtype=np.float64)
    lm = np.asarray(landmarks_px, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all() or lm.ndim != 2 or lm.shape[0] < NUM_MESH:
        return None
    scale = float(np.linalg.norm(t[:3, 0]))
    length = float(np.hypot(*(lm[263, :2] - lm[33, :2])))
    if not (scale > 0.0 and math.isfinite(length) and length > 0.0 and np.isfinite(lm[NOSE_TIP, :2]).all()):
        return None
    image_axes = (t[:3, :3] / scale * _FLIP[:, None])[:2]  # camera y up -> image y down; columns x, y, z
    out = np.empty((4, 2))
    out[0] = lm[NOSE_TIP, :2]
    out[1:] = length * image_axes.T
    return out
