"""The native input crops (models/crops.py, models/csrc/crops.cpp) against an independent float64 bilinear
reference, against OpenCV, on border cases, and in the attention pipeline (batch = single, cv2 fallback).

Tolerances:
- vs the float64 reference: the operator computes coordinates in float32 (per row in double, then c * m0 + x_row):
  for frames under 1024 px each coordinate is off by at most a few float32 ulps at 1024 (6.1e-5 px each), ~2e-4 px
  in all; bilinear interpolation is continuous with a slope of at most 255 levels per px, so the value is off by
  <= 0.05 levels, plus float32 rounding of the interpolation (< 1e-4 levels): 0.06 levels, i.e. 0.06/255 of the
  output range (times the output scale).
  (``round_levels=False``: the unrounded samples.)
- vs cv2.warpAffine + cvtColor (the default, ``round_levels=True``: each sample rounded to a level as cv2's uint8
  crop is): OpenCV 5 samples in float32 too, so the two differ only where a sample lies within float rounding of a
  .5 level boundary (its coordinates are rounded differently: ~1e-5 px): by exactly one level there, in a small
  fraction of the values (bound asserted: 1e-2; measured ~2e-4 on the sample clips' rotated crops, 8e-3 on the
  smooth frame at angle 0). The MediaPipe letterbox of a 640x480 frame is bit-identical. An older OpenCV (4.x:
  coordinates on a 1/32 px grid, <= 1/64 px off) differs by <= 2 G / 64 + 1 levels on a frame of gradient G
  levels per px; the smooth test frame has G <= 24 (checked): CV2_LEVELS = 1.8 covers both.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from models import crops, native
from models import detection as det
from models import roi as roi_mod
from models.errors import ModelError
from models.roi import Roi
from tests.model_support import kernel_level

pytestmark = pytest.mark.usefixtures("native_loaded")  # tests/conftest.py

REF_LEVELS = 0.06  # levels of 255 (module docstring)
CV2_LEVELS = 1.8
CV2_DIFFERING = 1e-2  # the fraction of values allowed to differ from cv2's by (at most) one level


def reference(frame: np.ndarray, m: np.ndarray, oh: int, ow: int, replicate: bool) -> np.ndarray:
    """Bilinear samples of ``frame`` (H, W, 3) at x = m0 c + m1 r + m2, y = m3 c + m4 r + m5 in float64, RGB,
    values in levels (0-255): neighbours floor(.) and floor(.) + 1, clamped into the frame (replicate) or 0 outside."""
    h, w = frame.shape[:2]
    r, c = np.mgrid[0:oh, 0:ow].astype(np.float64)
    x = m[0, 0] * c + m[0, 1] * r + m[0, 2]
    y = m[1, 0] * c + m[1, 1] * r + m[1, 2]
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[..., None], (y - y0)[..., None]
    src = frame.astype(np.float64)

    def px(yi: np.ndarray, xi: np.ndarray) -> np.ndarray:
        inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        v = src[np.clip(yi, 0, h - 1).astype(int), np.clip(xi, 0, w - 1).astype(int)]
        return v if replicate else v * inside[..., None]

    out = (1 - fy) * ((1 - fx) * px(y0, x0) + fx * px(y0, x0 + 1)) + fy * (
        (1 - fx) * px(y0 + 1, x0) + fx * px(y0 + 1, x0 + 1)
    )
    return out[..., ::-1]


def smooth_frame(h: int = 480, w: int = 640) -> np.ndarray:
    """A smooth BGR test image (gradients and slow waves; at most ~24 levels per px)."""
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    b = 127 + 100 * np.sin(x / 9.0) * np.cos(y / 13.0)
    g = 255 * x / w * 0.6 + 60 * np.sin((x + y) / 7.0) + 40
    r = 128 + 120 * np.cos(np.hypot(x - w / 3, y - h / 2) / 11.0)
    return np.clip(np.stack([b, g, r], axis=2), 0, 255).round().astype(np.uint8)


def random_frame(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


ROIS = (
    Roi(320.0, 240.0, 350.0, 0.0),
    Roi(300.5, 260.25, 341.7, 0.31),
    Roi(333.3, 222.2, 290.0, -0.8),
    Roi(350.0, 250.0, 380.0, 2.6),  # upside down
    Roi(20.0, 470.0, 300.0, 0.2),  # mostly outside the frame: replicated border
    Roi(900.0, -400.0, 100.0, 1.0),  # wholly outside
)


@pytest.mark.parametrize("roi", ROIS)
def test_mesh_crop_matches_float64_reference_on_every_level(roi: Roi, isa: str) -> None:
    frame = random_frame(480, 640)
    out = np.empty((192, 192, 3), np.float32)
    crops.affine_input(frame, roi_mod.crop_matrix_mediapipe(roi), out, 1.0 / 255.0, 0.0, True, round_levels=False)
    want = reference(frame, roi_mod.crop_matrix_mediapipe(roi), 192, 192, True) / 255.0
    np.testing.assert_allclose(out, want, rtol=0, atol=REF_LEVELS / 255.0)


@pytest.mark.parametrize("roi", ROIS)
def test_mesh_crop_matches_opencv(roi: Roi) -> None:
    frame = smooth_frame()
    steepest = max(np.abs(np.diff(frame.astype(int), axis=a)).max() for a in (0, 1))
    assert steepest <= 24  # the gradient bound the tolerance assumes
    out = np.empty((192, 192, 3), np.float32)
    crops.mesh_input(frame, roi, out)
    want = roi_mod.crop_mediapipe(frame, roi) * np.float32(1.0 / 255.0)  # the fallback's values, exactly
    np.testing.assert_allclose(out, want, rtol=0, atol=CV2_LEVELS / 255.0)
    assert np.mean(out != want) <= CV2_DIFFERING


@pytest.mark.parametrize(("h", "w"), [(480, 640), (640, 480), (333, 501), (128, 128), (7, 5), (1, 1)])
def test_detector_input_is_mediapipes_letterbox(h: int, w: int, isa: str) -> None:
    frame = random_frame(h, w, seed=h + w)
    x = np.empty((128, 128, 3), np.float32)
    lb = crops.detector_input(frame, x)
    rgb, want_lb = det.letterbox_mediapipe(frame)
    assert lb == want_lb
    want = det.to_input_tensor(rgb, -1.0, 1.0)[0]
    np.testing.assert_allclose(x, want, rtol=0, atol=CV2_LEVELS * 2.0 / 255.0)
    assert np.mean(x != want) <= CV2_DIFFERING
    m, _ = crops.letterbox_matrix(h, w)
    unrounded = np.empty_like(x)
    crops.affine_input(frame, m, unrounded, 2.0 / 255.0, -1.0, False, round_levels=False)
    ref = reference(frame, m, 128, 128, False) * (2.0 / 255.0) - 1.0
    np.testing.assert_allclose(unrounded, ref, rtol=0, atol=2 * REF_LEVELS / 255.0)
    if (h, w) == (480, 640):  # every sample on a pixel centre (5 px apart): the zero border above and below
        assert (x[:16] == -1.0).all() and (x[112:] == -1.0).all()
        np.testing.assert_array_equal(x, want)


def test_vector_levels_give_the_same_bits() -> None:
    """The AVX2 (8 pixels at a time) and AVX-512 (16) rotated crops do the same operations per pixel: equal bit for
    bit on widths that exercise the 16-, 8- and 1-pixel loops, on borders, and near the frame's last byte (its
    8-byte loads end there)."""
    levels = [lv for lv in native.runnable_isas() if lv in crops.VECTOR_LEVELS]
    if len(levels) < 2:
        pytest.skip(f"this CPU runs one vector level only ({levels})")
    frame = random_frame(333, 501, seed=11)
    cases = [
        (roi, n, rep, rnd)
        for roi in ROIS + (Roi(495.0, 330.0, 40.0, 0.7),)
        for n in (192, 29, 7)
        for rep in (True, False)
        for rnd in (True, False)
    ]
    got: dict[str, list[np.ndarray]] = {}
    for level in levels:
        with kernel_level(level):
            got[level] = []
            for roi, n, rep, rnd in cases:
                out = np.empty((n, n, 3), np.float32)
                crops.affine_input(frame, roi_mod.crop_matrix_mediapipe(roi, n), out, 1 / 255, 0.0, rep, rnd)
                got[level].append(out)
    for level in levels[1:]:
        for want, have in zip(got[levels[0]], got[level], strict=True):
            np.testing.assert_array_equal(have, want)


@pytest.mark.parametrize(("h", "w"), [(1, 1), (1, 7), (6, 1), (2, 2), (5, 7), (31, 17)])
@pytest.mark.parametrize("replicate", [True, False])
def test_tiny_and_odd_frames(h: int, w: int, replicate: bool, isa: str) -> None:
    frame = random_frame(h, w, seed=3)
    for angle in (0.0, 0.4, -2.0):
        m = roi_mod.crop_matrix_mediapipe(Roi(w / 2, h / 2, 2.5 * max(h, w), angle), 24)
        out = np.empty((24, 24, 3), np.float32)
        crops.affine_input(frame, m, out, 1.0 / 255.0, 0.0, replicate, round_levels=False)
        np.testing.assert_allclose(out, reference(frame, m, 24, 24, replicate) / 255.0, atol=REF_LEVELS / 255.0)
        crops.affine_input(frame, m, out, 1.0, 0.0, replicate)  # rounded: the levels of the reference, rounded
        ref = reference(frame, m, 24, 24, replicate)
        assert np.all((out == np.round(ref)) | (np.abs(ref - np.floor(ref) - 0.5) < 1e-3))


def test_non_contiguous_frames_read_through_their_strides() -> None:
    base = random_frame(500, 700, seed=5)
    roi = Roi(150.0, 120.0, 180.0, 0.25)
    views = (base[10:300, 20:400], base[::2, ::3], base[::-1], np.asfortranarray(base[:300, :400]))
    for view in views:
        out = np.empty((64, 64, 3), np.float32)
        crops.affine_input(view, roi_mod.crop_matrix_mediapipe(roi, 64), out, 1 / 255, 0.0, True, round_levels=False)
        want = reference(np.ascontiguousarray(view), roi_mod.crop_matrix_mediapipe(roi, 64), 64, 64, True) / 255.0
        np.testing.assert_allclose(out, want, rtol=0, atol=REF_LEVELS / 255.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_roi_is_a_model_error(bad: float) -> None:
    frame = random_frame(48, 64)
    out = np.zeros((16, 16, 3), np.float32)
    for roi in (Roi(bad, 10.0, 20.0, 0.0), Roi(10.0, 10.0, bad, 0.1), Roi(10.0, 10.0, 20.0, bad)):
        with pytest.raises(ModelError, match="non-finite"):
            crops.mesh_input(frame, roi, out)
    assert (out == 0).all()  # nothing written


def test_huge_finite_maps_stay_inside_the_frame(isa: str) -> None:
    """Coordinates that overflow float32 (inf, and inf - inf = NaN per pixel) clamp to the border: defined values
    in the frame's range, no crash (cv2.warpAffine crashes on such a map)."""
    frame = random_frame(30, 40, seed=9)
    for m in ([[1e30, -1e30, 5.0], [1e30, 1e30, -5.0]], [[1e300, 0.0, 0.0], [0.0, -1e300, 0.0]]):
        out = np.empty((32, 32, 3), np.float32)
        crops.affine_input(frame, np.array(m), out, 1.0 / 255.0, 0.0, True)
        assert np.isfinite(out).all() and out.min() >= 0.0 and out.max() <= 1.0


def test_bad_frames_and_buffers_are_refused() -> None:
    out = np.empty((8, 8, 3), np.float32)
    m = np.eye(2, 3)
    bad = (np.zeros((4, 4), np.uint8), np.zeros((4, 4, 4), np.uint8), np.zeros((4, 4, 3)), np.zeros((0, 4, 3), "u1"))
    for frame in bad:
        with pytest.raises(ModelError):
            crops.affine_input(frame, m, out, 1.0, 0.0, True)
    with pytest.raises(ValueError, match="contiguous"):
        crops.affine_input(np.zeros((4, 4, 3), np.uint8), m, np.empty((8, 8, 3), np.float32)[:, ::2], 1.0, 0.0, True)


def test_attention_pipeline_uses_native_crops_batch_equal_to_single() -> None:
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    pipe = AttentionPipeline(TorchBackend("cpu"), TorchAttentionBackend("cpu"))
    assert pipe.native_detector_input and pipe.native_mesh_crops == crops.mesh_native()
    frames = [smooth_frame(), random_frame(480, 640, 1), smooth_frame(240, 320)]
    rois = [ROIS[1], ROIS[2], Roi(160.0, 120.0, 150.0, 0.1)]
    single = [pipe.landmarks(f, r) for f, r in zip(frames, rois, strict=True)]
    batch = pipe.landmarks_batch(frames, rois)
    for a, b in zip(single, batch, strict=True):
        np.testing.assert_array_equal(a.landmarks, b.landmarks)
    x, lb = pipe.detector_input(frames[0])
    rgb, want_lb = det.letterbox_mediapipe(frames[0])
    assert lb == want_lb
    np.testing.assert_allclose(x, det.to_input_tensor(rgb, -1.0, 1.0), rtol=0, atol=1e-6)
    assert [len(d) for d in pipe.detect_batch(frames)] == [len(pipe.detect(f)) for f in frames]


def test_without_native_kernels_the_pipeline_keeps_opencv() -> None:
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    pipe = AttentionPipeline(TorchBackend("cpu", native=False), TorchAttentionBackend("cpu", native=False))
    assert not pipe.native_mesh_crops and not pipe.native_detector_input
    frame, roi = smooth_frame(), ROIS[1]
    out = np.empty((192, 192, 3), np.float32)
    pipe.mesh_input(frame, roi, out)
    np.testing.assert_array_equal(out, roi_mod.crop_mediapipe(frame, roi) * np.float32(1.0 / 255.0))
    rgb, _ = det.letterbox_mediapipe(frame)
    np.testing.assert_array_equal(pipe.detector_input(frame)[0], det.to_input_tensor(rgb, -1.0, 1.0))
