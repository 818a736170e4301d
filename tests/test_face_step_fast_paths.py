"""The face step's one-face and few-box paths give the numbers of the general (batched, array) code to the bit.

References: dms.face_geometry.face_geometry (the batched fit), MediaPipe's attention-mesh outputs recorded in
tests/data/attention_mesh_reference.npz (real landmarks), and the array forms written out here as they were
before these paths existed (decode scoring all 896 anchors, the 3x3 projection product, per-column bounds).
"""

from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from dms.face_geometry import (
    NUM_MESH,
    Camera,
    face_geometry,
    pose_fields,
    project_face,
    rotation_from_angles,
    with_geometry,
)
from models import detection as det
from models import roi as roi_mod
from models.types import FrameResult

REFERENCE = Path(__file__).resolve().parent / "data" / "attention_mesh_reference.npz"
WH = (640, 480)


def _real_faces() -> list[np.ndarray]:
    """MediaPipe's attention-mesh outputs (crop px, with depth) placed in a 640x480 frame: 478 points each."""
    ref = np.load(REFERENCE)
    rois = [
        roi_mod.Roi(320.0 + 9 * i, 240.0 - 5 * i, 260.0 + 4 * i, 0.05 * (i - 9)) for i in range(len(ref["net_mesh"]))
    ]
    out = []
    for raw, roi in zip(ref["net_mesh"], rois, strict=True):
        mesh = roi_mod.project_landmarks(raw.reshape(-1, 3), roi)
        out.append(np.vstack([mesh, mesh[[33, 133, 159, 145, 468 - 1, 263, 362, 386, 374, 4]]]))
    return out


def _degenerate(face: np.ndarray) -> list[np.ndarray]:
    """Bad inputs: each must give the batched fit's reason (and NaN transform) from the one-face path too."""
    nan, inf = face.copy(), face.copy()
    nan[100, 1] = np.nan
    inf[7, 2] = np.inf
    t = np.linspace(0.0, 1.0, len(face))
    line = np.stack([100 + 300 * t, 100 + 200 * t, 50 * t], axis=1)  # collinear in 3-D: no rotation
    flat_line = face.copy()
    flat_line[:, 1], flat_line[:, 2] = 240.0, 0.0
    point = np.repeat(face[:1], len(face), axis=0)
    outside = face + [700.0, 0.0, 0.0]
    huge_z = face.copy()
    huge_z[:, 2] *= 1e200
    huge_iris = face.copy()
    huge_iris[470:, 0] = 1e300
    return [nan, inf, line, flat_line, point, outside, huge_z, huge_iris, face * 1e-6, face[:, [1, 0, 2]]]


def _assert_same(a: np.ndarray | None, b: np.ndarray | None) -> None:
    if a is None or b is None:
        assert a is None and b is None
        return
    assert a.shape == b.shape and a.dtype == b.dtype
    np.testing.assert_array_equal(a, b)  # NaN equals NaN here; every finite value to the bit


def _batched_fields(lm: np.ndarray, wh: tuple[float, float]) -> tuple[np.ndarray, np.ndarray | None, str | None]:
    """The fields with_geometry set from face_geometry before the one-face path: the face as row 1 of a batch."""
    lm3 = np.asarray(lm, dtype=np.float64)[:, :3]
    other = project_face(rotation_from_angles(5.0, 0.0, 0.0), (0.0, 0.0, -60.0), (640, 480))
    other = np.vstack([other, other[: len(lm3) - NUM_MESH]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the batched fit never warns; neither may the one-face path
        geo = face_geometry(np.stack([other, lm3]), np.array([WH, wh], dtype=np.float64))
    return geo.transform[1], geo.metric_cm[1] if geo.reasons[1] is None else None, geo.reasons[1]


def test_one_face_fit_equals_the_batched_fit_on_real_random_and_degenerate_landmarks() -> None:
    rng = np.random.default_rng(20)
    real = _real_faces()
    faces = real + [real[0] + rng.normal(0.0, 3.0, real[0].shape) for _ in range(20)] + _degenerate(real[3])
    faces += [real[5][:NUM_MESH], real[6].astype(np.float32), np.hstack([real[7], real[7][:, :1]])]
    reasons = set()
    for wh in [(640, 480), (640.0, 480.5), (1280, 720), (0, 480)]:
        for lm in faces:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                got = pose_fields(lm, wh)
            want = _batched_fields(lm, wh)
            _assert_same(got[0], want[0])
            _assert_same(got[1], want[1])
            assert got[2] == want[2]
            reasons.add(got[2])
    # the cases above reach every reason of the fit (and a fitted pose)
    assert reasons == {
        None,
        "landmarks not finite",
        "landmarks too compact",
        "face mostly outside the frame",
        "degenerate landmarks",
        "invalid frame size",
    }


def test_with_geometry_of_one_face_equals_it_within_a_batch_and_keeps_the_shape_reason() -> None:
    real = _real_faces()
    lone = FrameResult(True, 1, landmarks=real[2], frame_wh=WH)
    pair = [FrameResult(True, 1, landmarks=real[1], frame_wh=WH), lone]
    one, batched = with_geometry([lone])[0], with_geometry(pair)[1]
    assert one.pose_reason is None and batched.pose_reason is None
    _assert_same(one.face_transform, batched.face_transform)
    _assert_same(one.metric_landmarks_cm, batched.metric_landmarks_cm)
    assert one.face_transform is not None and np.isfinite(one.face_transform).all()
    short = with_geometry([FrameResult(True, 1, landmarks=real[2][:400], frame_wh=WH)])[0]
    assert short.face_transform is None and short.pose_reason == f"landmarks must be (>= {NUM_MESH}, 3)"
    assert pose_fields(real[2][:, :2], WH) == (None, None, f"landmarks must be (>= {NUM_MESH}, 3)")
    # a frame size given as numpy numbers goes through the batched fit: the same fields
    np_wh = pose_fields(real[2], (np.int64(640), np.int64(480)))  # type: ignore[arg-type]
    _assert_same(np_wh[0], one.face_transform)
    _assert_same(np_wh[1], one.metric_landmarks_cm)


def _project_3x3(raw: np.ndarray, roi: roi_mod.Roi, crop: int = 192) -> np.ndarray:
    """The projection as one 3x3 affine product, written as before the fused form."""
    k = roi.size / crop
    a = np.array([[math.cos(roi.angle), -math.sin(roi.angle)], [math.sin(roi.angle), math.cos(roi.angle)]]) * k
    m = np.zeros((3, 3))
    m[:2, :2], m[2, 2] = a, k
    offset = np.array([roi.cx, roi.cy, 0.0])
    offset[:2] -= a.sum(axis=1) * (crop / 2.0)
    out: np.ndarray = np.asarray(raw, dtype=np.float64).reshape(-1, 3) @ m.T + offset
    return out


def test_projection_equals_the_3x3_product_and_the_formula() -> None:
    rng = np.random.default_rng(3)
    for _ in range(200):
        raw = (rng.random((478, 3)) * 192).astype(np.float32)
        roi = roi_mod.Roi(*(rng.random(3) * 500), float(rng.uniform(-math.pi, math.pi)))
        got = roi_mod.project_landmarks(raw, roi)
        np.testing.assert_array_equal(got, _project_3x3(raw, roi))
        # c + k R (u - 96) for x, y and k z, within float64 rounding
        k, c, s = roi.size / 192, math.cos(roi.angle), math.sin(roi.angle)
        u = raw.astype(np.float64) - [96.0, 96.0, 0.0]
        want = np.stack(
            [roi.cx + k * (c * u[:, 0] - s * u[:, 1]), roi.cy + k * (s * u[:, 0] + c * u[:, 1]), k * u[:, 2]], 1
        )
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_bounds_and_tracking_roi_equal_the_per_column_reductions() -> None:
    lm = _real_faces()[4]
    box = roi_mod.xy_bounds(lm)
    np.testing.assert_array_equal(box, np.concatenate([lm[:, :2].min(0), lm[:, :2].max(0)]))
    nan = lm.copy()
    nan[9, 0] = np.nan
    assert np.isnan(roi_mod.xy_bounds(nan)[[0, 2]]).all() and np.isfinite(roi_mod.xy_bounds(nan)[[1, 3]]).all()
    roi = roi_mod.roi_from_landmarks(lm)
    x0, y0, x1, y1 = box.tolist()
    p0, p1 = lm[33, :2], lm[263, :2]
    angle = -math.atan2(-(p1[1] - p0[1]), p1[0] - p0[0])
    assert (roi.cx, roi.cy, roi.size) == ((x0 + x1) / 2, (y0 + y1) / 2, 1.5 * max(x1 - x0, y1 - y0))
    assert roi.angle == pytest.approx(angle, abs=1e-15)
    assert roi_mod.roi_from_landmarks(lm, box_xyxy=box) == roi
    with pytest.raises(ValueError):
        roi_mod.xy_bounds(np.zeros((0, 3)))  # as numpy's min of nothing


def _decode_all(reg: np.ndarray, logits: np.ndarray, anchors: np.ndarray, min_score: float) -> tuple[np.ndarray, ...]:
    """decode scoring every anchor, as before the logit pre-test."""
    scores = 1.0 / (1.0 + np.exp(-np.clip(logits.reshape(-1).astype(np.float64), -80.0, 80.0)))
    keep = np.flatnonzero(scores > min_score)
    raw = reg.reshape(-1, 16)[keep].astype(np.float64) / 128
    anc = anchors[keep].astype(np.float64)
    centre, half = raw[:, 0:2] + anc, raw[:, 2:4] / 2.0
    boxes = np.concatenate([centre - half, centre + half], axis=1)
    kps = raw[:, 4:].reshape(-1, 6, 2) + anc[:, None, :]
    valid = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
    return boxes[valid], kps[valid], scores[keep][valid]


@pytest.mark.parametrize("min_score", [0.5, 0.1, 0.75, 0.999999, 1 - 2**-53, 1e-40, 5e-324, 0.5 + 1e-12])
def test_decode_with_the_logit_pre_test_equals_scoring_every_anchor(min_score: float) -> None:
    rng = np.random.default_rng(int(min_score * 1e6) % 1000)
    anchors = det.ssd_anchors()
    threshold = math.log(min_score) - math.log1p(-min_score)
    for k in range(60):
        reg = rng.normal(0.0, 10.0, (896, 16)).astype(np.float32)
        reg[:, 2:4] = np.abs(reg[:, 2:4]) * 3
        reg[rng.integers(896, size=20), 2] = -1.0  # empty boxes are dropped
        logits = rng.normal(-5.0, 5.0 * (1 + 100 * (k % 5 == 0)), 896).astype(np.float32)
        if k % 2:  # crowd the threshold: float32 logits within rounding of it
            logits = (threshold + rng.normal(0.0, 1e-5, 896)).astype(np.float32)
        logits[rng.integers(896, size=3)] = [np.nan, np.inf, -np.inf]
        for got, want in zip(
            det.decode(reg, logits, anchors, min_score), _decode_all(reg, logits, anchors, min_score), strict=True
        ):
            _assert_same(got, want)
    floor = det.logit_floor(min_score)
    if floor is not None:  # nothing at or below the floor can pass: its score is well below min_score
        e4 = math.exp(det.LOGIT_MARGIN) - 1.0
        gap = min_score * (1 - min_score) * e4 / (1 + (1 - min_score) * e4)  # p - sigmoid(floor), exactly
        assert min_score - 1.0 / (1.0 + math.exp(-floor)) >= 0.5 * gap > 20 * 2**-53 * min_score


def test_logit_floor_is_none_where_every_anchor_must_be_scored() -> None:
    assert det.logit_floor(0.0) is None and det.logit_floor(1.0) is None and det.logit_floor(1e-40) is None
    assert det.logit_floor(0.5) == pytest.approx(-det.LOGIT_MARGIN)


def test_weighted_nms_on_floats_equals_the_array_form(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(7)
    cases = []
    for k in range(300):
        n = int(rng.integers(0, 40))
        boxes = rng.random((n, 4)) * 10
        boxes[:, 2:] = boxes[:, :2] + rng.random((n, 2)) * [0.0, 3.0, 10.0, 10.0][k % 4]
        if k % 5 == 0 and n:
            boxes[rng.integers(n)] = boxes[rng.integers(n)][[0, 1, 0, 1]]  # zero area
        if k % 9 == 0 and n:
            boxes[rng.integers(n), 1] = np.nan  # not finite: the array form answers
        scores = rng.random(n)
        if k % 3 == 0 and n:
            scores[: n // 2] = scores[0]  # ties keep their order
        cases.append((boxes, rng.random((n, 6, 2)), scores, float(rng.choice([0.3, 0.0, 0.99, 1.0]))))
    fast = [det.weighted_nms(*c) for c in cases]
    monkeypatch.setattr(det, "FEW_BOXES", -1)
    with np.errstate(invalid="ignore"):
        slow = [det.weighted_nms(*c) for c in cases]
    for f, s in zip(fast, slow, strict=True):
        for got, want in zip(f, s, strict=True):
            _assert_same(got, want)
    assert sum(len(f[2]) for f in fast) > len(cases)  # several groups per case on average


def test_detections_in_frame_equal_the_letterbox_mapping() -> None:
    rng = np.random.default_rng(11)
    boxes, kps, scores = rng.random((3, 4)), rng.random((3, 6, 2)), rng.random(3)
    lb = det.Letterbox(0.2, 0.25, 0.0, 16.0)
    found = det.detections_in_frame(boxes, kps, scores, lb)
    assert len(found) == 3
    for d, b, k, s in zip(found, boxes, kps, scores, strict=True):
        _assert_same(d.box_xyxy, lb.to_frame(b.reshape(2, 2) * 128).reshape(4))
        _assert_same(d.keypoints, lb.to_frame(k * 128))
        assert type(d.score) is float and d.score == s
    assert det.detections_in_frame(np.zeros((0, 4)), np.zeros((0, 6, 2)), np.zeros(0), lb) == []
    with np.errstate(divide="ignore"):  # a zero scale (no letterbox makes one) maps to inf as the array form does
        flat = det.detections_in_frame(boxes, kps, scores, det.Letterbox(0.0, 0.25, 0.0, 16.0))
    assert np.isinf(flat[0].box_xyxy[[0, 2]]).all() and flat[0].box_xyxy[1] == found[0].box_xyxy[1]
    with pytest.raises(ValueError):
        det.detections_in_frame(boxes, kps, scores[:2], lb)


def test_the_face_stage_result_equals_with_geometry_of_the_bare_result() -> None:
    """FaceStage._accept builds its result once with the pose fields; with_geometry of the same result without
    them gives the same fields (checked through pose_fields, which _accept calls)."""
    lm = _real_faces()[8]
    bare = FrameResult(True, 1, landmarks=lm, frame_wh=WH)
    fitted = with_geometry([bare], Camera(50.0))[0]
    t, m, r = pose_fields(lm, WH, Camera(50.0))
    _assert_same(fitted.face_transform, t)
    _assert_same(fitted.metric_landmarks_cm, m)
    assert fitted.pose_reason == r is None
