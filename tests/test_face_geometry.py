"""MediaPipe's face geometry in numpy (dms/face_geometry.py): the data, the Procrustes solve, synthetic ground truth.

Ground truth: the canonical face model placed at known yaw/pitch/roll and positions in front of the camera and
imaged by the pinhole of the camera model (x, y) with FaceMesh's relative depth (z), optionally with landmark
noise; the fit must give the angles back.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from dms.face_geometry import (
    NUM_MESH,
    Camera,
    closed_rotation,
    face_geometry,
    geometry_model,
    pose_angles_deg,
    procrustes,
    procrustes_scale,
    project_face,
    rotation_from_angles,
    signed_sv_sum,
    with_geometry,
)
from dms.features import compute_frame_features, head_pose_deg, transform_pose_deg
from models.types import FrameResult

W, H = 1280, 720


def _angles(g: object) -> np.ndarray:
    return np.stack([g.yaw_deg, g.pitch_deg, g.roll_deg], axis=1)  # type: ignore[attr-defined]


def _place(u_px: float, v_px: float, depth_cm: float, cam: Camera | None = None) -> tuple[float, float, float]:
    """The camera-space translation that puts the model's origin at image offset (u, v) px from the centre."""
    f = (cam or Camera()).focal_length_px(H)
    return (u_px * depth_cm / f, -v_px * depth_cm / f, -depth_cm)


def test_the_canonical_face_is_mediapipes_mirror_symmetric_model() -> None:
    m = geometry_model()
    v = m.canonical_cm
    assert v.shape == (NUM_MESH, 3) and m.basis_ids.shape == (33,)
    mirrored = {tuple(np.round(r * [-1, 1, 1], 6)) for r in v}
    assert all(tuple(np.round(r, 6)) in mirrored for r in v)  # a typo in any off-centre vertex breaks this
    # basis: 3 points on the midline, 15 mirrored pairs with equal weights (MediaPipe's table)
    ids = {int(i): float(w) for i, w in zip(m.basis_ids, m.basis_weights, strict=True)}
    mid = [i for i in ids if v[i, 0] == 0.0]
    assert sorted(mid) == [4, 6, 10]
    for i in ids:
        if v[i, 0] != 0.0:
            j = [k for k in ids if np.allclose(v[k], v[i] * [-1, 1, 1])]
            assert len(j) == 1 and ids[j[0]] == pytest.approx(ids[i])
    assert sum(ids.values()) == pytest.approx(1.0)
    # axes: the nose tip (4) is the most forward basis point, the subject's right eye corner (33) at -x, chin down
    assert v[4, 2] == max(v[i, 2] for i in ids) and v[33, 0] < 0 < v[263, 0] and v[152, 1] < 0 < v[10, 1]


def test_procrustes_recovers_a_known_similarity_transform() -> None:
    m = geometry_model()
    src = m.canonical_cm[m.basis_ids]
    rot = rotation_from_angles(25.0, -10.0, 7.0)
    dst = (1.7 * src @ rot.T + np.array([3.0, -2.0, -55.0]))[None]
    s, r, t, _ = procrustes(dst, m)
    assert s[0] == pytest.approx(1.7, rel=1e-12) and procrustes_scale(dst, m)[0] == pytest.approx(1.7, rel=1e-12)
    np.testing.assert_allclose(r[0], rot, atol=1e-12)
    np.testing.assert_allclose(t[0], [3.0, -2.0, -55.0], atol=1e-10)
    # a mirrored target still gives a rotation (det +1), never a reflection
    _, r2, _, _ = procrustes(dst * np.array([-1.0, 1.0, 1.0]), m)
    assert np.linalg.det(r2[0]) == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("angles", "where"),
    [
        ((0.0, 0.0, 0.0), (0.0, 0.0, 60.0)),
        ((30.0, 0.0, 0.0), (0.0, 0.0, 60.0)),
        ((-45.0, 10.0, 5.0), (300.0, -200.0, 50.0)),
        ((20.0, -25.0, -10.0), (-500.0, 250.0, 90.0)),
        ((60.0, 20.0, 30.0), (450.0, 280.0, 40.0)),
    ],
)
def test_noiseless_projection_gives_the_pose_back_exactly(
    angles: tuple[float, float, float], where: tuple[float, float, float]
) -> None:
    rot = rotation_from_angles(*angles)
    t = _place(*where)
    g = face_geometry(project_face(rot, t, (W, H)), (W, H))
    assert g.reasons == (None,)
    np.testing.assert_allclose(_angles(g)[0], angles, atol=1e-9)
    np.testing.assert_allclose(g.transform[0, :3, :3], rot, atol=1e-10)  # scale 1: the model's own size
    np.testing.assert_allclose(g.transform[0, :3, 3], t, atol=1e-8)  # the depth too, in cm
    np.testing.assert_allclose(g.metric_cm[0], geometry_model().canonical_cm, atol=1e-9)


def test_noisy_landmarks_anywhere_in_the_frame_recover_the_angles_within_half_a_degree() -> None:
    """400 random poses (yaw +-60, pitch +-30, roll +-20 deg), 40-100 cm, anywhere within 70 % of the frame,
    1 px landmark noise (x, y, z) at 1280x720: MAE <= 0.5 deg per angle (measured 0.26 / 0.37 / 0.32), every error
    <= 2.5 deg (measured <= 1.6); the four-point estimate on the same landmarks is > 5 deg off on average."""
    rng = np.random.default_rng(1)
    truth, faces = [], []
    for _ in range(400):
        ang = (rng.uniform(-60, 60), rng.uniform(-30, 30), rng.uniform(-20, 20))
        t = _place(rng.uniform(-0.7, 0.7) * W / 2, rng.uniform(-0.7, 0.7) * H / 2, rng.uniform(40, 100))
        faces.append(project_face(rotation_from_angles(*ang), t, (W, H)) + rng.normal(0.0, 1.0, (NUM_MESH, 3)))
        truth.append(ang)
    lms, want = np.asarray(faces), np.asarray(truth)
    err = np.abs(_angles(face_geometry(lms, (W, H))) - want)
    assert (err.mean(axis=0) <= 0.5).all() and err.max() <= 2.5
    old = np.abs(np.asarray([head_pose_deg(lm) for lm in lms]) - want)
    assert (old.mean(axis=0) > 5.0).all()


def test_the_pose_does_not_depend_on_where_the_face_is_in_the_frame() -> None:
    """Same rotation at the centre and in a corner: the perspective fit gives the same angles; the four-point
    estimate (no camera model) reads the corner face as turned by several degrees."""
    rot = rotation_from_angles(15.0, 5.0, 0.0)
    centre = project_face(rot, _place(0.0, 0.0, 50.0), (W, H))
    corner = project_face(rot, _place(500.0, 280.0, 50.0), (W, H))
    g = face_geometry(np.stack([centre, corner]), (W, H))
    np.testing.assert_allclose(_angles(g)[1], _angles(g)[0], atol=1e-9)
    assert abs(head_pose_deg(corner)[0] - head_pose_deg(centre)[0]) > 3.0


def test_sign_conventions_follow_the_image() -> None:
    """yaw + = nose towards image right, pitch + = nose up, roll + = eye line clockwise (y down)."""
    base = project_face(np.eye(3), _place(0, 0, 60), (W, H))
    for (y, p, r), check in (
        ((20.0, 0.0, 0.0), lambda lm: lm[4, 0] - lm[[33, 263], 0].mean() > base[4, 0] - base[[33, 263], 0].mean()),
        ((0.0, 20.0, 0.0), lambda lm: lm[4, 1] - lm[[33, 263], 1].mean() < base[4, 1] - base[[33, 263], 1].mean()),
        ((0.0, 0.0, 20.0), lambda lm: lm[263, 1] > lm[33, 1]),
    ):
        lm = project_face(rotation_from_angles(y, p, r), _place(0, 0, 60), (W, H))
        assert check(lm)
        got = face_geometry(lm, (W, H))
        assert (got.yaw_deg[0], got.pitch_deg[0], got.roll_deg[0]) == pytest.approx((y, p, r), abs=1e-9)


def test_focal_length_and_field_of_view_are_one_camera() -> None:
    fov = Camera(63.0)
    f = (H / 2) / math.tan(math.radians(31.5))
    assert fov.focal_length_px(H) == pytest.approx(f)
    lm = project_face(rotation_from_angles(-30.0, 10.0, 0.0), _place(200, 100, 70), (W, H))
    a = face_geometry(lm, (W, H), fov)
    b = face_geometry(lm, (W, H), Camera(focal_px=f))
    np.testing.assert_allclose(a.transform, b.transform, atol=1e-9)
    # imaged by a long lens (f = 3000 px), fitted with it: exact; the default camera's guess is off but bounded
    tele = Camera(focal_px=3000.0)
    lm2 = project_face(rotation_from_angles(-30.0, 10.0, 0.0), _place(200, 100, 70, tele), (W, H), tele)
    assert face_geometry(lm2, (W, H), tele).yaw_deg[0] == pytest.approx(-30.0, abs=1e-9)
    assert abs(face_geometry(lm2, (W, H)).yaw_deg[0] + 30.0) < 5.0


def test_bad_input_gives_nan_and_a_reason_never_an_exception() -> None:
    good = project_face(rotation_from_angles(10.0, 0.0, 0.0), _place(0, 0, 60), (W, H))
    nan = good.copy()
    nan[7, 1] = math.nan
    outside = good + np.array([W * 0.9, 0.0, 0.0])
    faces = np.stack([good, nan, np.full_like(good, 5.0), outside])
    g = face_geometry(faces, (W, H))
    assert g.reasons == (None, "landmarks not finite", "landmarks too compact", "face mostly outside the frame")
    assert np.isfinite(g.transform[0]).all() and np.isnan(g.transform[1:]).all() and np.isnan(g.yaw_deg[1:]).all()
    assert g.yaw_deg[0] == pytest.approx(10.0, abs=1e-9)  # a bad face in the batch does not touch the others
    assert face_geometry(good, (0, H)).reasons == ("invalid frame size",)
    assert face_geometry(np.zeros((10, 3)), (W, H)).reasons[0].startswith("landmarks must be")  # type: ignore[union-attr]
    line = good.copy()
    line[:, 0], line[:, 2] = 640.0, 0.0  # every point on one vertical line: no rotation fits it
    assert face_geometry(line, (W, H)).reasons == ("degenerate landmarks",)
    flat = good.copy()
    flat[:, 2] = 0.0  # a flat face (no depth) still determines the rotation: defined, not an error
    assert face_geometry(flat, (W, H)).reasons == (None,)


def test_the_face_stage_result_carries_the_transform_and_the_features_use_it() -> None:
    rot = rotation_from_angles(-25.0, 8.0, 3.0)
    lm = project_face(rot, _place(100, 50, 55), (W, H))
    lm478 = np.vstack([lm, lm[[33, 133, 362, 263, 4, 263, 362, 33, 133, 4]]])  # stand-in iris rows
    res = FrameResult(face_present=True, num_faces=1, landmarks=lm478, presence_score=0.9, frame_wh=(W, H))
    (fitted,) = with_geometry([res])
    assert fitted.face_transform is not None and fitted.metric_landmarks_cm is not None
    assert fitted.metric_landmarks_cm.shape == (478, 3) and fitted.pose_reason is None
    assert transform_pose_deg(fitted.face_transform) == pytest.approx((-25.0, 8.0, 3.0), abs=1e-9)
    f = compute_frame_features(fitted)
    assert f is not None and (f.yaw_deg, f.pitch_deg, f.roll_deg) == pytest.approx((-25.0, 8.0, 3.0), abs=1e-9)
    # without the face stage's fit, the features fit it themselves from the frame size
    f2 = compute_frame_features(res)
    assert f2 is not None and f2.yaw_deg == pytest.approx(-25.0, abs=1e-9)
    # a bad face keeps its reason through to the features
    bad = FrameResult(face_present=True, num_faces=1, landmarks=np.full((478, 3), math.nan), frame_wh=(W, H))
    fb = compute_frame_features(with_geometry([bad])[0])
    assert fb is not None and math.isnan(fb.yaw_deg) and fb.pose_reason == "landmarks not finite"


def test_pose_angles_invert_rotation_from_angles() -> None:
    rng = np.random.default_rng(5)
    for _ in range(50):
        ang = (rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(-90, 90))
        y, p, r = pose_angles_deg(rotation_from_angles(*ang)[None])
        assert (y[0], p[0], r[0]) == pytest.approx(ang, abs=1e-9)


def test_pose_axes_for_rerun_point_where_the_head_does() -> None:
    from dms.face_geometry import pose_axes_px

    lm = project_face(rotation_from_angles(30.0, 0.0, 0.0), _place(0, 0, 60), (W, H))
    axes = pose_axes_px(face_geometry(lm, (W, H)).transform[0], lm)
    assert axes is not None
    iod = float(np.hypot(*(lm[263, :2] - lm[33, :2])))
    np.testing.assert_allclose(axes[0], lm[4, :2])
    # yaw 30: the nose axis points right by sin 30, the up axis straight up, the left axis right by cos 30
    np.testing.assert_allclose(axes[1:], iod * np.array([[math.cos(math.radians(30)), 0.0], [0.0, -1.0],
                                                         [math.sin(math.radians(30)), 0.0]]), atol=1e-9)  # fmt: skip
    assert pose_axes_px(np.full((4, 4), math.nan), lm) is None and pose_axes_px(None, lm) is None


def _svd_reference(m: np.ndarray) -> tuple[float, float, np.ndarray]:
    """(s1 + s2 + sign(det) s3, s2 / s1, U diag(1, 1, sign det) V^T) of a 3x3 by numpy's SVD."""
    u, s, vt = np.linalg.svd(m)
    sign = 1.0 if np.linalg.det(m) >= 0.0 else -1.0
    return float(s[0] + s[1] + sign * s[2]), float(s[1] / s[0]), u @ np.diag([1.0, 1.0, sign]) @ vt


def _matrix(sv: tuple[float, float, float], mirrored: bool, rng: np.random.Generator) -> np.ndarray:
    q1, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q2, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    m = q1 @ np.diag(sv) @ q2
    return m if (np.linalg.det(m) < 0.0) == mirrored else m * np.array([1.0, 1.0, -1.0])


def test_the_closed_form_3x3_solve_matches_the_svd_or_hands_over_to_it() -> None:
    """signed_sv_sum / closed_rotation against numpy's SVD on random matrices: generic, mirrored (det < 0),
    repeated singular values, a nearly flat target (s3 ~ 1e-9) and a thin one (s2 = 0.02 s1): the sum and the
    rotation to 1e-12 (s2 / s1, which only meets the 1e-3 conditioning limit, to 1e-7);
    where the closed form would lose digits (a mirrored target with s2 = s3, a line, zero, NaN) it answers None."""
    rng = np.random.default_rng(11)
    cases = [tuple(rng.uniform(0.1, 3.0, 3)) for _ in range(200)]
    cases += [(2.0, 2.0, 0.5), (2.0, 0.5, 0.5), (1.0, 1.0, 1.0), (3.0, 1.0, 1e-9), (1.0, 0.02, 0.0)]
    checked = 0
    for sv in cases:
        for mirrored in (False, True):
            s = sorted(sv, reverse=True)
            if mirrored and s[1] - s[2] < 0.05 * s[0]:
                continue  # the hand-over cases below
            m = _matrix(sv, mirrored, rng)
            total, ratio, rot = _svd_reference(m)
            got = signed_sv_sum(tuple(map(tuple, m)))  # type: ignore[arg-type]
            assert got is not None, (sv, mirrored)
            assert got[0] == pytest.approx(total, rel=1e-12, abs=1e-15)
            assert got[1] == pytest.approx(ratio, rel=1e-7)  # ~1e-8 where s1 = s2: only compared with 1e-3
            r = np.asarray(closed_rotation(tuple(map(tuple, m)), got[0]))  # type: ignore[arg-type]
            if s[1] + (-1 if mirrored else 1) * s[2] > 1e-6 * s[0] and s[1] > 1e-6 * s[0]:
                np.testing.assert_allclose(r, rot, atol=1e-12)
            np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
            assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
            checked += 1
    assert checked >= 380  # of 410: the mirrored ones with s2 within 5 % of s3 are the hand-over cases
    for sv, mirrored in (((2.0, 1.0, 1.0), True), ((1.0, 1.0, 1.0), True), ((1.0, 1e-4, 0.0), False)):
        assert signed_sv_sum(tuple(map(tuple, _matrix(sv, mirrored, rng)))) is None  # type: ignore[arg-type]
    assert signed_sv_sum(((0.0,) * 3,) * 3) is None and signed_sv_sum(((math.nan, 0.0, 0.0),) * 3) is None


def _reference_geometry(lm: np.ndarray, wh: tuple[int, int], cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """MediaPipe's five steps written out on the points with numpy's SVD (transform (4, 4), metric face (P, 3))."""
    m = geometry_model()
    w_k, src = m.basis_weights, m.canonical_cm[m.basis_ids]
    k = 1.0 / cam.focal_length_px(wh[1])  # near = 1
    near = (lm - np.array([wh[0] / 2, wh[1] / 2, 0.0])) * np.array([k, -k, k])
    offset = near[:NUM_MESH, 2].mean()

    def fit(dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        a_mean, b_mean = w_k @ src, w_k @ dst
        cov = (w_k[:, None] * (dst - b_mean)).T @ (src - a_mean)
        total, _, rot = _svd_reference(cov)
        scale = total / float(w_k @ ((src - a_mean) ** 2).sum(axis=1))
        return scale, rot, b_mean - scale * rot @ a_mean

    def unproject(pts: np.ndarray, scale: float) -> np.ndarray:
        depth = (pts[:, 2] - offset + 1.0) / scale
        return np.stack([pts[:, 0] * depth, pts[:, 1] * depth, -depth], axis=1)

    basis = near[m.basis_ids]
    s1 = fit(basis * np.array([1.0, 1.0, -1.0]))[0]
    s2 = fit(unproject(basis, s1))[0]
    scale, rot, t = fit(unproject(basis, s1 * s2))
    transform = np.eye(4)
    transform[:3, :3], transform[:3, 3] = scale * rot, t
    return transform, (unproject(near, s1 * s2) - t) @ rot / scale


def test_the_fast_fit_equals_mediapipes_steps_written_out_with_the_svd() -> None:
    """300 random faces (poses, places, noise, lenses), also mirrored (handedness flipped: the reflection fix),
    nearly flat (depth x 1e-3) and squashed to a thin band (height x 0.03): transform and metric face agree
    with the step-by-step SVD solve to 1e-9 (cm; the rotation part to 1e-11), one at a time and batched."""
    rng = np.random.default_rng(21)
    faces, cams = [], []
    for i in range(300):
        cam = Camera(focal_px=float(rng.uniform(500.0, 3000.0))) if i % 3 == 0 else Camera()
        rot = rotation_from_angles(rng.uniform(-70, 70), rng.uniform(-40, 40), rng.uniform(-40, 40))
        t = _place(rng.uniform(-0.5, 0.5) * W / 2, rng.uniform(-0.5, 0.5) * H / 2, rng.uniform(50, 120), cam)
        lm = project_face(rot, t, (W, H), cam) + rng.normal(0.0, rng.uniform(0.0, 3.0), (NUM_MESH, 3))
        kind = i % 5
        if kind == 1:
            lm[:, 0] = W - lm[:, 0]  # mirrored image
        elif kind == 2:
            lm[:, 2] *= 1e-3
        elif kind == 3:
            lm[:, 1] = H / 2 + 0.03 * (lm[:, 1] - H / 2)
        faces.append(np.vstack([lm, lm[:10]]))
        cams.append(cam)
    for lm, cam in zip(faces, cams, strict=True):
        got = face_geometry(lm, (W, H), cam)
        assert got.reasons == (None,)
        want_t, want_m = _reference_geometry(lm, (W, H), cam)
        np.testing.assert_allclose(got.transform[0, :3, :3], want_t[:3, :3], rtol=0, atol=1e-11)
        np.testing.assert_allclose(got.transform[0], want_t, rtol=0, atol=1e-9)
        np.testing.assert_allclose(got.metric_cm[0], want_m, rtol=0, atol=1e-9)
        y, p, r = pose_angles_deg(want_t[None, :3, :3])
        assert (got.yaw_deg[0], got.pitch_deg[0], got.roll_deg[0]) == pytest.approx((y[0], p[0], r[0]), abs=1e-9)
    default = [i for i, c in enumerate(cams) if c == Camera()]
    one = [face_geometry(faces[i], (W, H)) for i in default]
    batch = face_geometry(np.stack([faces[i] for i in default]), (W, H))
    np.testing.assert_array_equal(batch.transform, np.concatenate([g.transform for g in one]))
    np.testing.assert_array_equal(batch.metric_cm, np.concatenate([g.metric_cm for g in one]))


def test_absurd_magnitudes_give_a_reason_not_an_overflowing_face() -> None:
    """One mesh point at 1e200 px (x and depth): the metric face would overflow, so the face is degenerate, NaN,
    with no numpy warning; the same face scaled by 1e150 with its frame is still fitted (the fit is scale-free)."""
    good = project_face(rotation_from_angles(10.0, 0.0, 0.0), _place(0, 0, 60), (W, H))
    far = good.copy()
    far[5] = (1e200, 300.0, 1e200)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        g = face_geometry(far, (W, H))
        big = face_geometry(good * 1e150, (W * 1e150, H * 1e150))
    assert g.reasons == ("degenerate landmarks",) and np.isnan(g.metric_cm).all() and np.isnan(g.yaw_deg).all()
    assert big.reasons == (None,) and big.yaw_deg[0] == pytest.approx(10.0, abs=1e-9)
