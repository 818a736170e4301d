"""Pure pre/post-processing maths of the face models, against hand-computed values and inverse mappings."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from models import detection as det
from models import roi as roi_mod
from models.device import select_device
from models.errors import ModelError
from models.layers import BlazeBlock, FullFrameConv, Pointwise, SameConv2d, tf_same_pad
from tests.model_support import random_blaze_block


@pytest.mark.parametrize(
    ("size", "kernel", "stride", "expected"),
    [
        (128, 5, 2, (1, 2)),  # BlazeFace stem: total = 63*2 + 5 - 128 = 3
        (64, 3, 2, (0, 1)),  # stride-2 depthwise on an even map: all padding after
        (192, 3, 2, (0, 1)),  # FaceMesh stem
        (6, 3, 2, (0, 1)),
        (32, 3, 1, (1, 1)),  # stride 1: symmetric
        (3, 3, 3, (0, 0)),
    ],
)
def test_tf_same_padding_matches_tflite_formula(size: int, kernel: int, stride: int, expected: tuple[int, int]):
    assert tf_same_pad(size, kernel, stride) == expected


def test_anchors_layout():
    a = det.ssd_anchors()
    assert a.shape == (896, 2)
    # 16x16 map, 2 anchors per cell, row-major: anchors 0,1 at cell (0,0), 2,3 at cell (x=1, y=0)
    np.testing.assert_allclose(a[0], [0.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[1], a[0])
    np.testing.assert_allclose(a[2], [1.5 / 16, 0.5 / 16])
    np.testing.assert_allclose(a[32], [0.5 / 16, 1.5 / 16])
    # then the 8x8 map with 6 anchors per cell
    np.testing.assert_allclose(a[512:518], np.tile([0.5 / 8, 0.5 / 8], (6, 1)))
    np.testing.assert_allclose(a[-1], [7.5 / 8, 7.5 / 8])


def test_decode_hand_example():
    anchors = det.ssd_anchors()
    reg = np.zeros((896, 16), np.float32)
    logits = np.full(896, -10.0, np.float32)
    # anchor 2 is centred at (1.5/16, 0.5/16) = (12, 4) px; shift by (+8, +4) px, size 32x16 px
    reg[2, :4] = [8.0, 4.0, 32.0, 16.0]
    reg[2, 4:6] = [-3.0, 1.0]  # keypoint 0 relative to the anchor
    logits[2] = 2.0
    boxes, kps, scores = det.decode(reg, logits, anchors, 0.5)
    assert boxes.shape == (1, 4)
    np.testing.assert_allclose(boxes[0] * 128, [20 - 16, 8 - 8, 20 + 16, 8 + 8], atol=1e-4)
    np.testing.assert_allclose(kps[0, 0] * 128, [12 - 3, 4 + 1], atol=1e-4)
    np.testing.assert_allclose(kps[0, 1] * 128, [12, 4], atol=1e-4)  # zero offset = anchor centre
    assert scores[0] == pytest.approx(1 / (1 + math.exp(-2.0)))


def test_decode_clips_extreme_logits_and_drops_empty_boxes():
    anchors = det.ssd_anchors()
    reg = np.zeros((896, 16), np.float32)
    reg[:, 2:4] = 10.0
    logits = np.full(896, -1e4, np.float32)
    logits[5] = 1e4  # would overflow exp without the clip
    logits[6] = 1e4
    reg[6, 2] = -1.0  # negative width: invalid
    boxes, _, scores = det.decode(reg, logits, anchors, 0.5)
    assert len(boxes) == 1 and np.isfinite(scores).all() and scores[0] == pytest.approx(1.0)


def test_weighted_nms_averages_overlapping_boxes():
    boxes = np.array([[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0], [50.0, 50.0, 60.0, 60.0]])
    kps = np.zeros((3, 6, 2))
    kps[:, 0, 0] = [2.0, 4.0, 55.0]
    scores = np.array([0.9, 0.6, 0.7])
    b, k, s = det.weighted_nms(boxes, kps, scores, 0.3)
    assert len(s) == 2
    # IoU(box0, box1) = 90 / 110 > 0.3: merged with weights 0.9 and 0.6
    np.testing.assert_allclose(b[0], (0.9 * boxes[0] + 0.6 * boxes[1]) / 1.5)
    assert k[0, 0, 0] == pytest.approx((0.9 * 2 + 0.6 * 4) / 1.5)
    assert s.tolist() == [0.9, 0.7]  # the group keeps its best score
    np.testing.assert_allclose(b[1], boxes[2])


def test_iou_hand_values():
    box = np.array([0.0, 0.0, 2.0, 2.0])
    others = np.array([[1.0, 1.0, 3.0, 3.0], [5.0, 5.0, 6.0, 6.0], [0.0, 0.0, 2.0, 2.0]])
    np.testing.assert_allclose(det.iou_xyxy(box, others), [1 / 7, 0.0, 1.0])


@pytest.mark.parametrize(("h", "w"), [(480, 640), (240, 320), (144, 176), (512, 512), (2160, 3840), (300, 100)])
def test_letterbox_maps_points_back(h: int, w: int):
    frame = np.zeros((h, w, 3), np.uint8)
    # a bright dot at a known place; after letterboxing its brightest input pixel maps back near it
    y, x = int(h * 0.3), int(w * 0.7)
    r = max(2, max(h, w) // 64)
    cv2.circle(frame, (x, y), r, (255, 255, 255), -1)
    img, lb = det.letterbox(frame)
    assert img.shape == (128, 128, 3) and img.dtype == np.uint8
    iy, ix = np.unravel_index(np.argmax(img[:, :, 0].astype(int)), img.shape[:2])
    back = lb.to_frame(np.array([ix + 0.5, iy + 0.5]))
    assert abs(back[0] - (x + 0.5)) <= max(w, h) / 128 * 1.5
    assert abs(back[1] - (y + 0.5)) <= max(w, h) / 128 * 1.5
    # padding is black and symmetric about the image
    assert lb.pad_x == (128 - round(w * lb.scale_x)) // 2


def test_roi_angle_follows_eye_line():
    box = np.array([100.0, 100.0, 200.0, 180.0])
    level = roi_mod.roi_from_box(box, np.array([120.0, 130.0]), np.array([180.0, 130.0]))
    assert level.angle == pytest.approx(0.0)
    assert (level.cx, level.cy, level.size) == pytest.approx((150.0, 140.0, 150.0))
    # right eye lower than the left eye (image y down): the ROI x axis turns clockwise on screen, angle > 0
    tilted = roi_mod.roi_from_box(box, np.array([120.0, 130.0]), np.array([180.0, 190.0]))
    assert tilted.angle == pytest.approx(math.pi / 4)
    upside = roi_mod.roi_from_box(box, np.array([180.0, 130.0]), np.array([120.0, 130.0]))
    assert abs(upside.angle) == pytest.approx(math.pi)


@pytest.mark.parametrize("angle", [0.0, 0.3, -1.1, 2.5])
def test_crop_and_project_are_inverse(angle: float):
    """A dot drawn in the frame lands in the crop where project_landmarks maps back onto it."""
    frame = np.zeros((400, 500, 3), np.uint8)
    dot = (260.0, 170.0)
    cv2.circle(frame, (int(dot[0]), int(dot[1])), 3, (0, 0, 255), -1)  # red in BGR
    roi = roi_mod.Roi(240.0, 190.0, 160.0, angle)
    patch = roi_mod.crop(frame, roi)
    assert patch.shape == (192, 192, 3)
    red = patch[:, :, 0].astype(float)  # RGB crop: channel 0 is red
    ys, xs = np.nonzero(red > 0.5 * red.max())
    w = red[ys, xs]
    centre = np.array([[np.sum(xs * w) / w.sum() + 0.5, np.sum(ys * w) / w.sum() + 0.5, 0.0]])
    back = roi_mod.project_landmarks(centre, roi)
    np.testing.assert_allclose(back[0, :2], [dot[0] + 0.5, dot[1] + 0.5], atol=0.6)


def test_project_landmarks_hand_values():
    roi = roi_mod.Roi(100.0, 50.0, 96.0, math.pi / 2)
    raw = np.array([[96.0, 96.0, 10.0], [192.0, 96.0, -4.0], [96.0, 0.0, 0.0]])
    out = roi_mod.project_landmarks(raw, roi)
    # crop centre -> ROI centre; +x of the crop (half side = 48 px) -> +y of the frame when rotated 90 degrees
    np.testing.assert_allclose(out[0], [100.0, 50.0, 5.0], atol=1e-9)
    np.testing.assert_allclose(out[1], [100.0, 98.0, -2.0], atol=1e-9)
    np.testing.assert_allclose(out[2], [148.0, 50.0, 0.0], atol=1e-9)


def test_roi_from_landmarks_uses_bounds_and_eye_corners():
    lm = np.zeros((468, 3))
    lm[:, 0] = np.linspace(10, 110, 468)
    lm[:, 1] = np.linspace(20, 60, 468)
    lm[33, :2] = (30.0, 40.0)
    lm[263, :2] = (90.0, 40.0)
    r = roi_mod.roi_from_landmarks(lm)
    assert (r.cx, r.cy, r.size, r.angle) == pytest.approx((60.0, 40.0, 150.0, 0.0))


def test_select_device():
    assert select_device("cpu") == torch.device("cpu")
    assert select_device("auto").type in ("cpu", "cuda")
    with pytest.raises(ModelError, match="unknown device"):
        select_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(ModelError, match="CUDA is not available"):
            select_device("cuda")


@pytest.mark.parametrize(
    ("size", "kernel", "stride", "groups"), [(64, 3, 2, 8), (128, 5, 2, 1), (32, 3, 1, 8), (6, 3, 2, 8)]
)
def test_same_conv_matches_explicit_tf_padding(size: int, kernel: int, stride: int, groups: int):
    """The grown-kernel trick equals F.pad(TF 'SAME' amounts) followed by an unpadded convolution."""
    torch.manual_seed(0)
    conv = SameConv2d(8 if groups > 1 else 3, 8, kernel, stride, size, groups=groups)
    conv.load_state_dict(conv.state_dict())  # the post-load hook rebuilds the grown kernel
    x = torch.randn(1, conv.conv.in_channels, size, size)
    before, after = tf_same_pad(size, kernel, stride)
    expected = conv.conv(F.pad(x, (before, after, before, after)))
    with torch.inference_mode():
        got = conv(x.contiguous(memory_format=torch.channels_last))
    assert got.shape == expected.shape
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def test_matmul_layers_match_convolutions():
    torch.manual_seed(1)
    pw = Pointwise(16, 24)
    x = torch.randn(2, 16, 5, 7).contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(pw(x), F.conv2d(x, pw.weight, pw.bias), rtol=1e-5, atol=1e-5)
    full = FullFrameConv(32, 10, 3)
    y = torch.randn(2, 32, 3, 3).contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(full(y), F.conv2d(y, full.weight, full.bias).flatten(1), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("size", "stride", "channels"), [(3, 1, 32), (6, 2, 128), (3, 1, 128)])
def test_dense_depthwise_matches_convolution(size: int, stride: int, channels: int):
    torch.manual_seed(2)
    conv = SameConv2d(channels, channels, 3, stride, size, groups=channels)
    conv.load_state_dict(conv.state_dict())
    assert conv.dense
    x = torch.randn(2, channels, size, size).contiguous(memory_format=torch.channels_last)
    with torch.inference_mode():
        expected = conv(x)
        rows = conv.dense_rows(x.permute(0, 2, 3, 1).reshape(-1, channels))
    got = rows.view(2, conv.out_size, conv.out_size, channels).permute(0, 3, 1, 2)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("size", "stride", "channels"), [(8, 1, 64), (4, 1, 64), (7, 2, 16), (6, 1, 8)])
def test_gathered_depthwise_matches_explicit_tf_padding(size: int, stride: int, channels: int):
    """The gathered-taps depthwise form equals F.pad(TF 'SAME' amounts) + an unpadded depthwise convolution."""
    torch.manual_seed(3)
    conv = SameConv2d(channels, channels, 3, stride, size, groups=channels)
    conv.load_state_dict(conv.state_dict())  # the post-load hook rebuilds the taps and their weights
    assert conv.gather and not conv.dense
    x = torch.randn(2, channels, size, size)
    before, after = tf_same_pad(size, 3, stride)
    expected = conv.conv(F.pad(x, (before, after, before, after)))
    with torch.inference_mode():
        rows = conv.rows(x.permute(0, 2, 3, 1).reshape(-1, channels))
    got = rows.view(2, conv.out_size, conv.out_size, channels).permute(0, 3, 1, 2)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)


def _reference_block(block: BlazeBlock, x: torch.Tensor) -> torch.Tensor:
    """dw 3x3 with TF 'SAME' padding -> 1x1 -> + skip (max-pool on stride 2, zero-padded channels) -> act,
    written with plain F.conv2d / F.max_pool2d / F.pad."""
    before, after = tf_same_pad(block.size, 3, block.stride)
    dw = block.dw.conv
    h = F.conv2d(F.pad(x, (before, after, before, after)), dw.weight, dw.bias, block.stride, groups=block.cin)
    h = F.conv2d(h, block.pw.weight, block.pw.bias)
    skip = F.max_pool2d(x, 2, 2) if block.stride == 2 else x
    h = h + F.pad(skip, (0, 0, 0, 0, 0, block.cout - block.cin))
    return torch.relu(h) if isinstance(block.act, torch.nn.ReLU) else F.prelu(h, block.act.weight)


@pytest.mark.parametrize(
    ("cin", "cout", "stride", "size", "act", "consume"),
    [
        (16, 16, 1, 12, "prelu", True),  # skip accumulated in place into the input rows
        (16, 16, 1, 12, "prelu", False),
        (16, 16, 2, 12, "relu", False),  # skip = fresh max-pool: accumulated in place
        (16, 24, 1, 12, "relu", True),  # widening: padded skip, never in place
        (32, 32, 1, 3, "prelu", True),  # dense depthwise form
    ],
)
def test_blaze_block_matches_reference_and_keeps_shared_input(
    cin: int, cout: int, stride: int, size: int, act: str, consume: bool
):
    block = random_blaze_block(cin, cout, stride, size, act, consume, seed=4)
    x = torch.randn(2, cin, size, size).contiguous(memory_format=torch.channels_last)
    kept = x.clone()
    with torch.inference_mode():
        expected = _reference_block(block, x)
        got = block(x)  # forward never overwrites its input
        torch.testing.assert_close(x, kept, rtol=0, atol=0)
        torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-5)
        rows = x.permute(0, 2, 3, 1).reshape(-1, cin).clone()
        out_rows = block.rows(rows)
    assert block.accumulate == (cin == cout and (stride == 2 or consume))
    torch.testing.assert_close(
        out_rows.view(2, block.out_size, block.out_size, cout).permute(0, 3, 1, 2), expected, rtol=1e-5, atol=1e-5
    )
    if not (block.accumulate and stride == 1):
        torch.testing.assert_close(rows, kept.permute(0, 2, 3, 1).reshape(-1, cin), rtol=0, atol=0)
