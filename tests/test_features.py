"""Per-frame features against hand-computed values (paper Appendix, Algorithm 1) and geometric invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dms.features import (
    FrameFeatures,
    compute_frame_features,
    eye_feature_vector,
    features_from_landmarks,
    head_pose_deg,
    motion_entropy,
    mouth_feature_vector,
)
from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX, FrameResult

# ---------------------------------------------------------------- EFV


def test_efv_hand_computed() -> None:
    # p1 (0,0), p2 (1,1), p3 (2,1), p4 (3,0), p5 (2,-1), p6 (1,-1): |p2-p6| = 2, |p3-p5| = 2, |p1-p4| = 3
    eye = np.array([[0, 0], [1, 1], [2, 1], [3, 0], [2, -1], [1, -1]], float)
    assert eye_feature_vector(eye) == pytest.approx((2 + 2) / (2 * 3))


def test_efv_asymmetric_hand_computed() -> None:
    # |p2-p6| = |(1,2)-(1,-1)| = 3, |p3-p5| = |(3,1)-(2,0)| = sqrt(2), |p1-p4| = |(0,0)-(4,3)| = 5
    eye = np.array([[0, 0], [1, 2], [3, 1], [4, 3], [2, 0], [1, -1]], float)
    assert eye_feature_vector(eye) == pytest.approx((3 + math.sqrt(2)) / 10)


def test_efv_closed_and_degenerate() -> None:
    closed = np.array([[0, 0], [1, 0], [2, 0], [3, 0], [2, 0], [1, 0]], float)
    assert eye_feature_vector(closed) == 0.0
    zero_width = np.zeros((6, 2))
    assert math.isnan(eye_feature_vector(zero_width))
    with pytest.raises(ValueError):
        eye_feature_vector(np.zeros((5, 2)))


# ---------------------------------------------------------------- MFV


def test_mfv_hand_computed() -> None:
    # left corner, upper L->R, right corner, lower L->R: pairs (p12,p16) = 2, (p13,p17) = 3, (p14,p18) = 2
    mouth = np.array([[0, 0], [1, -1], [2, -1.5], [3, -1], [4, 0], [1, 1], [2, 1.5], [3, 1]], float)
    assert mouth_feature_vector(mouth) == pytest.approx((2 + 3 + 2) / (3 * 4))
    assert math.isnan(mouth_feature_vector(np.zeros((8, 2))))


def test_mfv_pairs_are_vertical_opposites_with_mesh_order() -> None:
    """INNER_MOUTH_IDX order makes each pair vertical: a vertical opening gives height / width exactly."""
    lm = np.zeros((468, 3))
    xs = [0.0, 10.0, 20.0, 30.0, 40.0, 10.0, 20.0, 30.0]
    ys = [0.0, -5.0, -5.0, -5.0, 0.0, 5.0, 5.0, 5.0]
    for k, idx in enumerate(INNER_MOUTH_IDX):
        lm[idx, :2] = xs[k], ys[k]
    assert mouth_feature_vector(lm[list(INNER_MOUTH_IDX), :2]) == pytest.approx(10.0 / 40.0)


# ---------------------------------------------------------------- H_F(X)


def test_entropy_two_bins_hand_computed() -> None:
    # points on a line at x = -3, -1, 1, 3: centroid 0, l = 3, 1, 1, 3, mu = 2, sigma = 1, width mu/sigma = 2,
    # i_max = int(3/2 + 1) = 2; l = 1 -> I_1, l = 3 -> I_2; q = (1/2, 1/2); H = ln 2
    pts = np.array([[-3, 0], [-1, 0], [1, 0], [3, 0]], float)
    assert motion_entropy(pts) == pytest.approx(math.log(2))


def test_entropy_uneven_bins_hand_computed() -> None:
    # (0,0), (1,0), (-1,0), (0,4): centroid (0,1); l = 1, sqrt 2, sqrt 2, 3; mu = (4 + 2 sqrt 2)/4 = 1.70711;
    # sigma = sqrt(mean((l - mu)^2)) = 0.76537; width = 2.23044; l/width = 0.448, 0.634, 0.634, 1.345
    # -> counts (3, 1); H = -(0.75 ln 0.75 + 0.25 ln 0.25) = 0.562335
    pts = np.array([[0, 0], [1, 0], [-1, 0], [0, 4]], float)
    assert motion_entropy(pts) == pytest.approx(-(0.75 * math.log(0.75) + 0.25 * math.log(0.25)))
    assert motion_entropy(pts) == pytest.approx(0.562335, abs=1e-6)


def test_entropy_degenerate_cases() -> None:
    assert motion_entropy(np.zeros((0, 2))) == 0.0  # no points
    assert motion_entropy(np.array([[3.0, 4.0]])) == 0.0  # one point
    assert motion_entropy(np.array([[1.0, 1.0]] * 5)) == 0.0  # all at one place: mu = 0
    assert motion_entropy(np.array([[0.0, 0.0], [2.0, 2.0]])) == 0.0  # two points: equal distances, sigma = 0
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ring = np.c_[5 * np.cos(ang), 5 * np.sin(ang)]
    assert motion_entropy(ring) == 0.0  # regular polygon: sigma = 0 (up to round-off)
    assert math.isnan(motion_entropy(np.array([[0.0, 0.0], [np.nan, 1.0], [2.0, 0.0]])))
    with pytest.raises(ValueError):
        motion_entropy(np.zeros(3))


@settings(max_examples=60, deadline=None)
@given(
    st.integers(min_value=3, max_value=40),
    st.floats(min_value=-np.pi, max_value=np.pi),
    st.floats(min_value=-500, max_value=500),
    st.integers(min_value=0, max_value=10_000),
)
def test_entropy_invariants(n: int, angle: float, shift: float, seed: int) -> None:
    """Rigid motion leaves H_F unchanged; H_F is bounded by ln N (at most N non-empty intervals)."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(0, 30, size=(n, 2))
    rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    h = motion_entropy(pts)
    assert 0.0 <= h <= math.log(n) + 1e-12
    assert motion_entropy(pts @ rot.T + shift) == pytest.approx(h, abs=1e-9)


# ---------------------------------------------------------------- head pose


def _face(yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Synthetic 3D mesh: eye corners on x, forehead/chin on y, nose towards the camera (-z), then rotated.

    The rotation is applied to the face's normal n = (0, 0, -1) by rotating about the camera's y axis (yaw:
    nose to image right), x axis (pitch: nose up) and z axis (roll: clockwise in the image, y down).
    """
    lm = np.zeros((468, 3))
    lm[33] = (-40, 0, 0)
    lm[263] = (40, 0, 0)
    lm[10] = (0, -60, 0)
    lm[152] = (0, 70, 0)
    lm[1] = (0, 10, -30)  # nose tip
    a, b, c = map(math.radians, (yaw, pitch, roll))
    ry = np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    rx = np.array([[1, 0, 0], [0, math.cos(b), math.sin(b)], [0, -math.sin(b), math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    rot = rz @ ry @ rx  # pitch first, then yaw, then roll
    out: np.ndarray = lm @ rot.T + np.array([200.0, 150.0, 0.0])
    return out


def test_head_pose_frontal_is_zero() -> None:
    assert head_pose_deg(_face()) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


@pytest.mark.parametrize(
    ("yaw", "pitch", "roll"), [(30, 0, 0), (-45, 0, 0), (0, 20, 0), (0, -15, 0), (0, 0, 25), (0, 0, -10)]
)
def test_head_pose_single_axis(yaw: float, pitch: float, roll: float) -> None:
    face = _face(yaw, pitch, roll)
    # independent check of the sign convention from the nose tip position
    nose_dx = face[1, 0] - 0.5 * (face[33, 0] + face[263, 0])
    if yaw:
        assert math.copysign(1, nose_dx) == math.copysign(1, yaw)
    assert head_pose_deg(face) == pytest.approx((yaw, pitch, roll), abs=1e-6)


def test_head_pose_combined_and_degenerate() -> None:
    assert head_pose_deg(_face(20, 10, -15)) == pytest.approx((20, 10, -15), abs=1e-6)
    assert head_pose_deg(_face(-35, -12, 8)) == pytest.approx((-35, -12, 8), abs=1e-6)
    assert all(math.isnan(v) for v in head_pose_deg(np.zeros((468, 3))))


# ---------------------------------------------------------------- FrameResult -> FrameFeatures


def _mesh_with_eyes(efv_right: float, efv_left: float) -> np.ndarray:
    lm = _face()
    for idx, cx, e in ((RIGHT_EYE_IDX, -25.0, efv_right), (LEFT_EYE_IDX, 25.0, efv_left)):
        h = e * 20.0  # width 20 px: EFV = h / 20
        pts = [
            (cx - 10, 0),
            (cx - 3, -h / 2),
            (cx + 3, -h / 2),
            (cx + 10, 0),
            (cx + 3, h / 2),
            (cx - 3, h / 2),
        ]
        for i, p in zip(idx, pts, strict=True):
            lm[i, :2] = np.array(p) + (200.0, 150.0)
    return lm


def test_compute_frame_features_from_result() -> None:
    lm = _mesh_with_eyes(0.3, 0.2)
    res = FrameResult(face_present=True, num_faces=1, landmarks=lm, presence_score=0.9)
    f = compute_frame_features(res)
    assert isinstance(f, FrameFeatures)
    assert (f.efv_right, f.efv_left, f.efv) == pytest.approx((0.3, 0.2, 0.25))
    assert f.yaw_deg == pytest.approx(0.0, abs=1e-9)
    assert f.interocular_px == pytest.approx(70.0)  # outer corners 33 (x=-35) and 263 (x=35)
    assert f.presence_score == 0.9
    assert math.isfinite(f.h_f) and f.h_f >= 0.0


def test_no_face_and_invalid_landmarks() -> None:
    assert compute_frame_features(FrameResult.no_face("no face detected")) is None
    lm = _mesh_with_eyes(0.3, 0.3)
    lm[list(RIGHT_EYE_IDX)] = np.nan
    f = features_from_landmarks(lm)
    assert f.efv == pytest.approx(0.3)  # the other eye still defines it
    assert math.isnan(f.efv_right) and math.isnan(f.h_f)
    assert not f.valid
    with pytest.raises(ValueError):
        features_from_landmarks(np.zeros((10, 3)))


def test_eye_and_mouth_points_are_refined_points() -> None:
    """EFV and MFV read points that MediaPipe's refinement overwrites (eye contours, lips), so with the refined
    478 landmarks they follow the refined eyelids and lips."""
    from models.attention_mesh import LIPS_TO_MESH
    from models.iris import LEFT_EYE_CONTOUR_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH
    from models.types import INNER_MOUTH_IDX, LEFT_EYE_IDX, RIGHT_EYE_IDX

    assert set(RIGHT_EYE_IDX) <= set(RIGHT_EYE_CONTOUR_TO_MESH[:16])  # the eyelid part of the contour
    assert set(LEFT_EYE_IDX) <= set(LEFT_EYE_CONTOUR_TO_MESH[:16])
    assert set(INNER_MOUTH_IDX) <= set(LIPS_TO_MESH[20:40])  # lower inner (11) and upper inner (9) lips
