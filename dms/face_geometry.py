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

Cost (one core, under 100 us per face called one at a time, ``python -m bench geometry``): every target is linear in
the near-plane basis points, so the three passes need only the basis's moments (one product over its 33 points)
and two 3x3 solves (pass 3's cross-covariance is pass 2's divided by s2), done on Python floats in closed form
(:func:`signed_sv_sum`, :func:`closed_rotation`; LAPACK's SVD where that form would lose digits); the 478-point
metric face is one product at the end. One face (the face stage's step) goes through :func:`pose_fields`: the
same steps and products without the batch's stacking and packing.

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
from contextlib import nullcontext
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
    moments: np.ndarray  # (K, 4) [w_k (a_k - mean), w_k]: the right factor of every sum the fit needs
    src_cw_sum: tuple[float, float, float]  # sum_k w_k (a_k - mean): 0 up to rounding, kept for exactness
    src_mean_floats: tuple[float, float, float]  # src_mean as Python floats (the per-face solve's arithmetic)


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
    moments = np.hstack([cw, weights[:, None]])
    cw_sum = cw.sum(axis=0)
    for arr in (canonical, ids, weights, mean, cw, moments):
        arr.setflags(write=False)
    floats = (float(cw_sum[0]), float(cw_sum[1]), float(cw_sum[2])), (float(mean[0]), float(mean[1]), float(mean[2]))
    return GeometryModel(canonical, ids, weights, mean, cw, spread, moments, *floats)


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

    def near_per_px(self, frame_h: float) -> float:
        """Near-plane units per px (the frustum height at the near plane over the frame height)."""
        if self.focal_px > 0.0:
            return NEAR / self.focal_px
        return 2.0 * NEAR * math.tan(0.5 * math.radians(self.vertical_fov_deg)) / frame_h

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


Rows3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
FAST_MIN_GAP = 1e-2  # the closed form answers where sigma2 + sign(det) sigma3 >= this share of sigma1, else the SVD


def _cross_cov(dst: np.ndarray, model: GeometryModel) -> np.ndarray:
    """sum_k w_k b_k (a_k - a_mean)^T for targets ``dst`` (N, K, 3): (N, 3, 3)."""
    cov: np.ndarray = np.swapaxes(dst, 1, 2) @ model.src_cw
    return cov


def _svd_solve(cov: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For cross-covariances (N, 3, 3) = U S V^T by LAPACK's SVD: the signed sum trace(E S) = s1 + s2 + sign s3
    (E = diag(1, 1, sign det), the reflection fix), s2 / s1 and the rotation U E V^T (det +1)."""
    u, sv, vt = np.linalg.svd(cov)
    sign = np.where(np.linalg.det(cov) < 0.0, -1.0, 1.0)
    u[:, :, 2] *= sign[:, None]
    total: np.ndarray = sv[:, 0] + sv[:, 1] + sign * sv[:, 2]
    ratio: np.ndarray = sv[:, 1] / sv[:, 0]
    rot: np.ndarray = u @ vt
    return total, ratio, rot


def procrustes_scale(dst: np.ndarray, model: GeometryModel) -> np.ndarray:
    """The scale s of the weighted orthogonal Procrustes fit of the basis onto ``dst`` (N, K, 3), without R:
    s = trace(E S) / spread, S the singular values of the cross-covariance, E the reflection fix."""
    scale: np.ndarray = _svd_solve(_cross_cov(dst, model))[0] / model.src_spread
    return scale


def procrustes(
    dst: np.ndarray, model: GeometryModel
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted orthogonal Procrustes of the basis onto ``dst`` (N, K, 3): minimise sum_k w_k |s R a_k + t - b_k|^2
    over R (det +1), s, t. Returns (s (N,), R (N, 3, 3), t (N, 3), second / largest singular value of the
    cross-covariance (N,): near 0 when the target is a line or a point, so R is not determined; a flat target
    still determines it, the third axis by orthogonality). By SVD; :func:`face_geometry` uses the closed form
    of :func:`signed_sv_sum` and :func:`closed_rotation` for the same numbers."""
    total, ratio, rot = _svd_solve(_cross_cov(dst, model))
    scale = total / model.src_spread
    dst_mean = np.einsum("k,nkc->nc", model.basis_weights, dst)
    trans = dst_mean - scale[:, None] * (rot @ model.src_mean)
    return scale, rot, trans, ratio


def _det3(m: Rows3) -> float:
    (a, b, c), (d, e, f), (g, h, i) = m
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _gram3(m: Rows3) -> Rows3:
    """m^T m."""
    (a, b, c), (d, e, f), (g, h, i) = m
    ab, ac, bc = a * b + d * e + g * h, a * c + d * f + g * i, b * c + e * f + h * i
    return (a * a + d * d + g * g, ab, ac), (ab, b * b + e * e + h * h, bc), (ac, bc, c * c + f * f + i * i)


def signed_sv_sum(m: Rows3) -> tuple[float, float] | None:
    """(s1 + s2 + sign(det m) s3, s2 / s1) of the singular values s1 >= s2 >= s3 of a 3x3 ``m`` in closed form;
    None where that form would lose digits (s2 + sign s3 < ``FAST_MIN_GAP`` s1: a line, a point, a mirrored
    target with s2 = s3; not finite), for the SVD to answer.

    With A = m^T m (eigenvalues l_i = s_i^2): l1 by the trigonometric solution of A's characteristic cubic
    (q = tr A / 3, p^2 = tr (A - q)^2 / 6, r = det(A - q) / 2 p^3, l1 = q + 2 p cos(acos(r) / 3)); s1 = sqrt l1;
    and as l2 + l3 = tr A - l1 and s1 s2 s3' = det m (s3' = sign(det m) s3), (s2 + s3')^2 = tr A - l1 + 2 det m / s1.
    The sum is stationary in l1 where s1 = s2 (where the cubic's root is least accurate), so it keeps full
    precision; s2^2 is the larger root of t^2 - (tr A - l1) t + (det m)^2 / l1 (s2 / s1 to ~1e-8 where s1 = s2,
    enough for the ``MIN_CONDITIONING`` test it serves)."""
    det = _det3(m)
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = _gram3(m)
    tr = a00 + a11 + a22
    if not (math.isfinite(tr) and math.isfinite(det) and tr > 0.0):
        return None
    q = tr / 3.0
    b00, b11, b22 = a00 - q, a11 - q, a22 - q
    p = math.sqrt((b00 * b00 + b11 * b11 + b22 * b22 + 2.0 * (a01 * a01 + a02 * a02 + a12 * a12)) / 6.0)
    l1 = q
    if p > 1e-12 * q:  # else A = q I: all singular values equal
        det_b = b00 * (b11 * b22 - a12 * a12) - a01 * (a01 * b22 - a12 * a02) + a02 * (a01 * a12 - b11 * a02)
        r = min(1.0, max(-1.0, det_b / (2.0 * p * p * p)))
        l1 = q + 2.0 * p * math.cos(math.acos(r) / 3.0)
    s1 = math.sqrt(l1)
    gap2 = tr - l1 + 2.0 * det / s1
    if not gap2 >= (FAST_MIN_GAP * s1) ** 2:
        return None
    rest = tr - l1  # l2 + l3
    l2 = 0.5 * (rest + math.sqrt(max(rest * rest - 4.0 * det * det / l1, 0.0)))
    return s1 + math.sqrt(gap2), math.sqrt(l2 / l1)


def closed_rotation(m: Rows3, total: float) -> Rows3:
    """The rotation U E V^T of ``m`` = U S V^T (E = diag(1, 1, sign det m)), given ``total`` = s1 + s2 + s3'
    from :func:`signed_sv_sum` (s3' = sign(det m) s3).

    R = m P^-1 with P = V diag(s1, s2, s3') V^T, and by Cayley-Hamilton for P (invariants i1 = total,
    i2 = (i1^2 - tr m^T m) / 2, i3 = det m): R = ((i1^2 - i2) m + i1 cof(m) - m m^T m) / (i1 i2 - i3), cof(m) the
    cofactor matrix (det(m) m^-T). The denominator is (s1 + s2)(s1 + s3')(s2 + s3'), > 0 where
    :func:`signed_sv_sum` answers."""
    (a, b, c), (d, e, f), (g, h, i) = m
    (g00, g01, g02), (_, g11, g12), (_, _, g22) = _gram3(m)
    det = _det3(m)
    i2 = 0.5 * (total * total - (g00 + g11 + g22))
    km, inv = total * total - i2, 1.0 / (total * i2 - det)
    kc = total

    def row(x: float, y: float, z: float, c0: float, c1: float, c2: float) -> tuple[float, float, float]:
        """One row of R from the row (x, y, z) of m and of its cofactor matrix."""
        return (
            (km * x + kc * c0 - (x * g00 + y * g01 + z * g02)) * inv,
            (km * y + kc * c1 - (x * g01 + y * g11 + z * g12)) * inv,
            (km * z + kc * c2 - (x * g02 + y * g12 + z * g22)) * inv,
        )

    return (
        row(a, b, c, e * i - f * h, f * g - d * i, d * h - e * g),
        row(d, e, f, c * h - b * i, a * i - c * g, b * g - a * h),
        row(g, h, i, b * f - c * e, c * d - a * f, a * e - b * d),
    )


def _solve(m: Rows3, rotation: bool) -> tuple[float, float, Rows3 | None]:
    """(s1 + s2 + sign s3, s2 / s1, the rotation U E V^T when asked) of one 3x3: closed form, else the SVD."""
    fast = signed_sv_sum(m)
    if fast is not None:
        return fast[0], fast[1], closed_rotation(m, fast[0]) if rotation else None
    cov = np.asarray(m, dtype=np.float64)[None]
    if not np.isfinite(cov).all():
        return math.nan, math.nan, None
    with np.errstate(all="ignore"):
        total, ratio, rot = _svd_solve(cov)
    r = rot[0].tolist()
    return float(total[0]), float(ratio[0]), ((r[0][0], r[0][1], r[0][2]), (r[1][0], r[1][1], r[1][2]),
                                              (r[2][0], r[2][1], r[2][2]))  # fmt: skip


def _pose_angles_one_deg(r: Rows3) -> tuple[float, float, float]:
    """:func:`pose_angles_deg` of one rotation, on floats: with F R F = [ex ey ez] (F = diag(1, -1, -1)),
    ex = (r00, -r10, -r20), ey_z = r21, ez_z = r22."""
    yaw = math.degrees(math.atan2(-r[2][0], math.hypot(r[0][0], r[1][0])))
    pitch = math.degrees(-math.atan2(r[2][1], r[2][2]))
    roll = math.degrees(math.atan2(-r[1][0], r[0][0]))
    return yaw, pitch, roll


def _input_reason(
    lm: np.ndarray, i: int, sums: list[float], lo: list[float], hi: list[float], wh: list[float], model: GeometryModel
) -> str | None:
    """Why face ``i`` of ``lm`` (N, P, 3) cannot be fitted (None when it can), from its frame size ``wh`` and the
    sums (x, y, z), minima and maxima (x, y) of its 468 mesh points: frame size, finiteness, MediaPipe's
    compactness limit (here on the extent: all points within ``TOO_COMPACT`` of the frame size), the basis weight
    outside the frame (> ``MAX_OUTSIDE_WEIGHT``; looked at only when the mesh leaves the frame)."""
    if not (1.0 <= wh[0] < math.inf and 1.0 <= wh[1] < math.inf):
        return "invalid frame size"
    if not math.isfinite(sums[0] + sums[1] + sums[2]):
        return "landmarks not finite"
    if not max((hi[0] - lo[0]) / wh[0], (hi[1] - lo[1]) / wh[1]) > TOO_COMPACT:
        return "landmarks too compact"
    if lo[0] < 0.0 or lo[1] < 0.0 or hi[0] > wh[0] or hi[1] > wh[1]:
        b = lm[i, model.basis_ids, :2]
        if float(((b < 0.0) | (b > np.asarray(wh))).any(axis=1) @ model.basis_weights) > MAX_OUTSIDE_WEIGHT:
            return "face mostly outside the frame"
    return None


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
    sizes: list[list[float]] = wh.tolist() * n if wh.shape[0] == 1 else wh.tolist()
    if lm.ndim != 3 or lm.shape[1] < NUM_MESH or lm.shape[2] < 3 or len(sizes) != n:
        return _nan_geometry(n, 0, (f"landmarks must be (N, >= {NUM_MESH}, 3), got {lm.shape}",) * n)
    lm = lm[:, :, :3]
    lm_t = np.ascontiguousarray(lm.transpose(0, 2, 1))  # (N, 3, P): reductions over the points run contiguous
    mesh = lm_t[:, :, :NUM_MESH]
    sums, lo, hi = mesh.sum(axis=2).tolist(), mesh.min(axis=2).tolist(), mesh.max(axis=2).tolist()
    reasons = [_input_reason(lm, i, sums[i], lo[i], hi[i], sizes[i], model) for i in range(n)]
    idx = [i for i, r in enumerate(reasons) if r is None]
    if not idx:
        return _nan_geometry(n, lm.shape[1], tuple(reasons))
    every = len(idx) == n
    sel_t = lm_t if every else lm_t[idx]
    bounded = all(max(-min(lo[i]), *hi[i]) < _BOUND for i in idx)  # no product of two px values can overflow
    with nullcontext() if bounded else np.errstate(all="ignore"):
        feats = np.empty((len(idx), 5, model.basis_ids.size))  # x, y, z, x z, y z px of the basis
        feats[:, :3] = sel_t.take(model.basis_ids, axis=2)
        np.multiply(feats[:, :2], feats[:, 2:3], out=feats[:, 3:])
        moments = (feats @ model.moments).tolist()
    fits = [
        _fit_face(moments[j], cam.near_per_px(sizes[i][1]), sizes[i], sums[i][2] / NUM_MESH, model)
        for j, i in enumerate(idx)
    ]
    packed = np.array([_NAN_FIT if f is None else f for f in fits])  # (M, 37): transform, angles, coefficients
    transform, angles = packed[:, :16].reshape(-1, 4, 4), packed[:, 16:19].T
    coeffs = packed[:, 19:].reshape(-1, 6, 3)
    # the metric face is finite where the fit is and no product in it can overflow (the mesh's px and the
    # coefficients below 1e100 in size); else it is looked at (a failed fit's coefficients are NaN)
    good = [f is not None and _bounded(f[19:]) for f in fits]
    if bounded and all(good):
        metric = _metric_cm(sel_t, coeffs)
    else:
        with np.errstate(all="ignore"):
            metric = _metric_cm(sel_t, coeffs)
            good = np.isfinite(metric[:, :NUM_MESH].sum(axis=(1, 2))).tolist()
    if every and all(good):
        return FaceGeometry(transform, angles[0], angles[1], angles[2], metric, tuple(reasons))
    out = _nan_geometry(n, lm.shape[1], tuple(reasons))
    for j, i in enumerate(idx):
        if not good[j]:
            reasons[i] = "degenerate landmarks"
            continue
        out.transform[i], out.metric_cm[i] = transform[j], metric[j]
        out.yaw_deg[i], out.pitch_deg[i], out.roll_deg[i] = angles[:, j]
    return replace(out, reasons=tuple(reasons))


def _nan_geometry(n: int, p: int, reasons: tuple[str | None, ...]) -> FaceGeometry:
    nan = np.full(n, math.nan)
    return FaceGeometry(
        np.full((n, 4, 4), math.nan), nan, nan.copy(), nan.copy(), np.full((n, p, 3), math.nan), reasons
    )


_NAN_FIT = (math.nan,) * 37
_BOUND = 1e100  # |value| below which a sum of six products of two such values cannot overflow


def _fit_face(
    moments: list[list[float]], near_per_px: float, size: list[float], z_mean_px: float, model: GeometryModel
) -> tuple[float, ...] | None:
    """MediaPipe's steps for one face, from the ``moments`` (5, 4) of its basis: the sums over the basis of
    (x, y, z, x z, y z) px times (w (a - a_mean), w); None where the fit is degenerate. Returns 37 numbers: the
    transform (4, 4, row by row), (yaw, pitch, roll) deg and the coefficients of :func:`_metric_cm` (6, 3).

    On the near plane a basis point is n = k (x - w/2, h/2 - y, z) (k = ``near_per_px``); MediaPipe's targets are
    linear in those, so their cross-covariances and means come from the moments:
    pass 1, (n_x, n_y, -n_z): a scale s1; pass 2, (n_z + c)/(s1 near) (n_x, n_y, -near) with c = near - mean n_z
    over the mesh: a scale s2; pass 3 is pass 2's target divided by s2, so its cross-covariance is pass 2's / s2
    (the same rotation, scale s = 1 up to rounding) and its mean pass 2's / s2; t = mean - s R a_mean."""
    (px, py, pz, pxz, pyz), (w0, w1, w2) = moments, model.src_cw_sum
    k, cx, cy = near_per_px, 0.5 * size[0], 0.5 * size[1]
    kk, c = k * k, NEAR - k * z_mean_px
    # sum_k n (w (a - mean), w) and sum_k n n_z (...) on the near plane, from the px moments (sum w = 1)
    fx = (k * (px[0] - cx * w0), k * (px[1] - cx * w1), k * (px[2] - cx * w2), k * (px[3] - cx))
    fy = (-k * (py[0] - cy * w0), -k * (py[1] - cy * w1), -k * (py[2] - cy * w2), -k * (py[3] - cy))
    fz = (k * pz[0], k * pz[1], k * pz[2], k * pz[3])
    fxz = (
        kk * (pxz[0] - cx * pz[0]), kk * (pxz[1] - cx * pz[1]), kk * (pxz[2] - cx * pz[2]), kk * (pxz[3] - cx * pz[3])
    )
    kk = -kk
    fyz = (
        kk * (pyz[0] - cy * pz[0]), kk * (pyz[1] - cy * pz[1]), kk * (pyz[2] - cy * pz[2]), kk * (pyz[3] - cy * pz[3])
    )
    spread = model.src_spread
    s1 = _solve(((fx[0], fx[1], fx[2]), (fy[0], fy[1], fy[2]), (-fz[0], -fz[1], -fz[2])), rotation=False)[0]
    s1 /= spread
    if not s1 > _EPS:
        return None
    u = 1.0 / (s1 * NEAR)
    mx = ((fxz[0] + c * fx[0]) * u, (fxz[1] + c * fx[1]) * u, (fxz[2] + c * fx[2]) * u, (fxz[3] + c * fx[3]) * u)
    my = ((fyz[0] + c * fy[0]) * u, (fyz[1] + c * fy[1]) * u, (fyz[2] + c * fy[2]) * u, (fyz[3] + c * fy[3]) * u)
    nu = -NEAR * u
    mz = (nu * (fz[0] + c * w0), nu * (fz[1] + c * w1), nu * (fz[2] + c * w2), nu * (fz[3] + c))
    total, conditioning, rot = _solve(((mx[0], mx[1], mx[2]), (my[0], my[1], my[2]), (mz[0], mz[1], mz[2])), True)
    s2 = total / spread
    if not (s2 > _EPS and conditioning > MIN_CONDITIONING and rot is not None):
        return None
    scale = total / s2 / spread  # pass 3: s = trace(E S / s2) / spread
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot
    a0, a1, a2 = model.src_mean_floats
    tx = mx[3] / s2 - scale * (r00 * a0 + r01 * a1 + r02 * a2)
    ty = my[3] / s2 - scale * (r10 * a0 + r11 * a1 + r12 * a2)
    tz = mz[3] / s2 - scale * (r20 * a0 + r21 * a1 + r22 * a2)
    transform = (
        (scale * r00, scale * r01, scale * r02, tx,
         scale * r10, scale * r11, scale * r12, ty,
         scale * r20, scale * r21, scale * r22, tz,
         0.0, 0.0, 0.0, 1.0)
    )  # fmt: skip
    if not (scale > _EPS and math.isfinite(sum(transform))):
        return None
    t = (tx, ty, tz)
    return transform + _pose_angles_one_deg(rot) + _metric_coeffs(rot, scale, t, k, (cx, cy), c, s1 * s2)


def _metric_coeffs(
    rot: Rows3, scale: float, t: tuple[float, float, float], k: float, centre: tuple[float, float], c: float,
    s12: float,
) -> tuple[float, ...]:
    """The 18 coefficients of :func:`_metric_cm` (6 rows of 3): the metric face is (b - t) Q with Q = R / s (row
    vectors), b = d (n_x, n_y, -near) the last pass's target (d = (n_z + c) / (s1 s2 near), n = k (x - cx, cy - y,
    z)); per px point that is (al z + be)(x A_x + y A_y + A_c) - t Q with A_x = k Q_0, A_y = -k Q_1,
    A_c = k (cy Q_1 - cx Q_0) - near Q_2, al = k / (s1 s2 near), be = c / (s1 s2 near); expanded over
    (x z, y z, x, y, z, 1): rows al A_x, al A_y, be A_x, be A_y, al A_c, be A_c - t Q."""
    (cx, cy), (tx, ty, tz) = centre, t
    inv_s = 1.0 / scale
    q0, q1, q2 = ((r[0] * inv_s, r[1] * inv_s, r[2] * inv_s) for r in rot)
    inv_depth = 1.0 / (s12 * NEAR)
    al, be = k * inv_depth, c * inv_depth
    ax, ay = (k * q0[0], k * q0[1], k * q0[2]), (-k * q1[0], -k * q1[1], -k * q1[2])
    ac = (
        k * (cy * q1[0] - cx * q0[0]) - NEAR * q2[0],
        k * (cy * q1[1] - cx * q0[1]) - NEAR * q2[1],
        k * (cy * q1[2] - cx * q0[2]) - NEAR * q2[2],
    )
    return (
        al * ax[0], al * ax[1], al * ax[2],
        al * ay[0], al * ay[1], al * ay[2],
        be * ax[0], be * ax[1], be * ax[2],
        be * ay[0], be * ay[1], be * ay[2],
        al * ac[0], al * ac[1], al * ac[2],
        be * ac[0] - (tx * q0[0] + ty * q1[0] + tz * q2[0]),
        be * ac[1] - (tx * q0[1] + ty * q1[1] + tz * q2[1]),
        be * ac[2] - (tx * q0[2] + ty * q1[2] + tz * q2[2]),
    )  # fmt: skip


def _bounded(values: Sequence[float]) -> bool:
    """All ``values`` finite and below ``_BOUND`` in size (a NaN makes the sum NaN)."""
    return math.isfinite(sum(values)) and -_BOUND < min(values) and max(values) < _BOUND


def _metric_cm(lm_t: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """The landmarks (M, P, 3) in the canonical frame, cm, from their px ``lm_t`` (M, 3, P): the last pass's
    target b = (n_z + c)/(s1 s2 near) (n_x, n_y, -near) taken back by (b - t) R / s, which per point is
    d (x A_x + y A_y + a0) - t R / s with d = al z + be, i.e. (x z, y z, x, y, z, 1) @ ``coeffs`` (M, 6, 3)."""
    m, _, p = lm_t.shape
    u = np.empty((m, 6, p))
    np.multiply(lm_t[:, 0:2], lm_t[:, 2:3], out=u[:, 0:2])
    u[:, 2:5] = lm_t
    u[:, 5] = 1.0
    out: np.ndarray = np.swapaxes(u, 1, 2) @ coeffs
    return out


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


PoseFields = tuple[np.ndarray | None, np.ndarray | None, str | None]
_NAN_TRANSFORM = np.full((4, 4), math.nan)
_NAN_TRANSFORM.setflags(write=False)


def pose_fields(
    landmarks_px: np.ndarray, frame_wh: tuple[int, int] | tuple[float, float], camera: Camera | None = None
) -> PoseFields:
    """The head-pose fields of one face-stage result (``face_transform``, ``metric_landmarks_cm``,
    ``pose_reason``), exactly as :func:`with_geometry` sets them: the steps of :func:`face_geometry` for one face
    with the same reductions and matrix products (the same numbers to the bit), without the batch's stacking and
    packing. ``landmarks_px`` (P >= 468, >= 3) px; a ``frame_wh`` that is not two Python numbers goes through
    :func:`face_geometry`. Never raises on bad values (NaN transform and a reason)."""
    shape = np.shape(landmarks_px)
    if len(shape) != 2 or shape[1] < 3 or shape[0] < NUM_MESH:
        return None, None, f"landmarks must be (>= {NUM_MESH}, 3)"
    lm = np.asarray(landmarks_px, dtype=np.float64)
    w_any, h_any = frame_wh
    if type(w_any) not in (int, float) or type(h_any) not in (int, float):
        geo = face_geometry(lm[None, :, :3], np.array([frame_wh], dtype=np.float64), camera)
        fitted = geo.reasons[0] is None
        return geo.transform[0], geo.metric_cm[0] if fitted else None, geo.reasons[0]
    size = [float(w_any), float(h_any)]
    model = geometry_model()
    lm = lm[:, :3]
    lm_t = np.ascontiguousarray(lm.T)  # (3, P), as face_geometry's (N, 3, P)
    mesh = lm_t[:, :NUM_MESH]
    sums, lo, hi = mesh.sum(axis=1).tolist(), mesh.min(axis=1).tolist(), mesh.max(axis=1).tolist()
    reason = _input_reason(lm[None], 0, sums, lo, hi, size, model)
    if reason is not None:
        return _NAN_TRANSFORM.copy(), None, reason
    bounded = max(-min(lo), *hi) < _BOUND
    with nullcontext() if bounded else np.errstate(all="ignore"):
        feats = np.empty((5, model.basis_ids.size))
        feats[:3] = lm_t.take(model.basis_ids, axis=1)
        np.multiply(feats[:2], feats[2:3], out=feats[3:])
        moments = (feats @ model.moments).tolist()
    fit = _fit_face(moments, (camera or Camera()).near_per_px(size[1]), size, sums[2] / NUM_MESH, model)
    if fit is None:
        return _NAN_TRANSFORM.copy(), None, "degenerate landmarks"
    coeffs = np.array(fit[19:]).reshape(6, 3)
    if bounded and _bounded(fit[19:]):
        metric = _metric_one(lm_t, coeffs)
    else:
        with np.errstate(all="ignore"):
            metric = _metric_one(lm_t, coeffs)
            if not math.isfinite(float(metric[:NUM_MESH].sum())):
                return _NAN_TRANSFORM.copy(), None, "degenerate landmarks"
    return np.array(fit[:16]).reshape(4, 4), metric, None


def _metric_one(lm_t: np.ndarray, coeffs: np.ndarray) -> np.ndarray:
    """:func:`_metric_cm` of one face: ``lm_t`` (3, P) px, ``coeffs`` (6, 3) -> (P, 3) cm (the same product)."""
    u = np.empty((6, lm_t.shape[1]))
    np.multiply(lm_t[0:2], lm_t[2:3], out=u[0:2])
    u[2:5] = lm_t
    u[5] = 1.0
    out: np.ndarray = u.T @ coeffs
    return out


def with_geometry(results: Sequence[FrameResult], camera: Camera | None = None) -> list[FrameResult]:
    """The face-stage results with their head-pose fit (``face_transform``, ``metric_landmarks_cm``,
    ``pose_reason``): one vectorised fit over the faces with landmarks and a frame size that have none yet
    (:func:`pose_fields` when there is one such face)."""
    out = list(results)
    todo = [
        i
        for i, r in enumerate(out)
        if r.face_present and r.landmarks is not None and r.frame_wh is not None and r.face_transform is None
    ]
    if len(todo) == 1:
        one = out[todo[0]]
        assert one.landmarks is not None and one.frame_wh is not None
        transform, metric, reason = pose_fields(one.landmarks, one.frame_wh, camera)
        if transform is None:
            out[todo[0]] = replace(one, pose_reason=reason)
        else:
            out[todo[0]] = replace(one, face_transform=transform, metric_landmarks_cm=metric, pose_reason=reason)
        return out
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
