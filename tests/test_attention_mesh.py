"""The attention face mesh: MediaPipe's custom operators against hand-computed cases from their definitions (and
torch's grid_sample), the refinement merge against MediaPipe's tables, the whole network against MediaPipe's own
runtime on the same crops, and the end-to-end landmarks against MediaPipe's face_mesh (refine_landmarks=True).

The MediaPipe outputs are recorded in tests/data/attention_mesh_reference.npz by ``python -m
bench.mediapipe_reference`` (mediapipe 0.10.21 in the benchmark venv); CI needs no mediapipe."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from models.attention import EYELID_POINTS, merge_refinement, refinement_sources
from models.attention_mesh import LIPS_TO_MESH, AttentionOutputs
from models.iris import LEFT_EYE_CONTOUR_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH
from models.mediapipe_ops import (
    landmarks_to_transform_matrix,
    transform_landmarks,
    transform_tensor_bilinear,
    transform_tensor_bilinear_rows,
    transform_tensor_bilinear_taps,
)

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
REFERENCE = ROOT / "tests" / "data" / "attention_mesh_reference.npz"
NET_TOL_PX = 1e-3  # raw outputs vs MediaPipe's runtime, 192-px crop pixels (measured 3e-4)
E2E_TOL_PX = 0.5  # every landmark of every face vs MediaPipe's face_mesh, frame pixels (measured max 0.45)


def _rect_landmarks(theta: float) -> torch.Tensor:
    """Corners of the axis-aligned rectangle x in [2, 10], y in [3, 7], rotated by theta about the origin;
    points 0 -> 1 run along the rectangle's long side."""
    pts = torch.tensor([[2.0, 3.0], [10.0, 3.0], [2.0, 7.0], [10.0, 7.0]], dtype=torch.float64)
    c, s = math.cos(theta), math.sin(theta)
    rot = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    return torch.cat([pts @ rot.T, torch.zeros(4, 1, dtype=torch.float64)], 1)[None]


def test_landmarks_to_transform_matrix_axis_aligned():
    # rotation 0; bounds 8 x 4 centred at (6, 5); scale 1.5 on a 16x16 crop: 0.75 and 0.375 px per crop px;
    # translation = centre - A (8, 8)
    m = landmarks_to_transform_matrix(_rect_landmarks(0.0), torch.arange(4), 0, 1, (16, 16), (1.5, 1.5))
    expected = torch.tensor(
        [[0.75, 0.0, 0.0, 0.0], [0.0, 0.375, 0.0, 2.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]],
        dtype=torch.float64,
    )
    torch.testing.assert_close(m[0], expected)


def test_landmarks_to_transform_matrix_rotated_quarter_turn():
    # the same rectangle turned by +90 deg: the crop's x axis follows the 0 -> 1 line, now +y of the frame, so
    # A = R(90) diag(0.75, 0.375) = [[0, -0.375], [0.75, 0]]; the centre (6, 5) turns to (-5, 6)
    m = landmarks_to_transform_matrix(_rect_landmarks(math.pi / 2), torch.arange(4), 0, 1, (16, 16), (1.5, 1.5))
    torch.testing.assert_close(m[0, :2, :2], torch.tensor([[0.0, -0.375], [0.75, 0.0]], dtype=torch.float64))
    centre = m[0, :2, :2] @ torch.tensor([8.0, 8.0], dtype=torch.float64) + m[0, :2, 3]
    torch.testing.assert_close(centre, torch.tensor([-5.0, 6.0], dtype=torch.float64))
    # crop point (16, 8), the middle of the right edge, is half the 1.5x-scaled 8-px side along the line
    edge = m[0, :2, :2] @ torch.tensor([16.0, 8.0], dtype=torch.float64) + m[0, :2, 3]
    torch.testing.assert_close(edge, torch.tensor([-5.0, 12.0], dtype=torch.float64))


def _linear_map() -> torch.Tensor:
    """(1, 4, 4, 1) NHWC map f(y, x) = 10 y + x: bilinear interpolation of it is exact."""
    y, x = torch.meshgrid(torch.arange(4.0), torch.arange(4.0), indexing="ij")
    return (10 * y + x).reshape(1, 4, 4, 1)


def _matrix(a00: float, a01: float, a10: float, a11: float, tx: float, ty: float) -> torch.Tensor:
    m = torch.eye(4)
    m[0, 0], m[0, 1], m[0, 3] = a00, a01, tx
    m[1, 0], m[1, 1], m[1, 3] = a10, a11, ty
    return m[None]


def test_transform_tensor_bilinear_identity_and_half_steps():
    f = _linear_map()
    # identity: t = (u + 1/2) - 1/2 = u, every pixel read back
    out = transform_tensor_bilinear(f, _matrix(1, 0, 0, 1, 0, 0), (4, 4))
    torch.testing.assert_close(out, f)
    # x scaled by 1/2 with +1/4: t_x = (u + 1/2) / 2 + 1/4 - 1/2 = u / 2, so columns sample x = 0, 0.5, 1, 1.5
    out = transform_tensor_bilinear(f, _matrix(0.5, 0, 0, 1, 0.25, 0), (4, 4))
    expected = 10 * torch.arange(4.0)[:, None] + torch.tensor([0.0, 0.5, 1.0, 1.5])[None, :]
    torch.testing.assert_close(out[0, :, :, 0], expected)


def test_transform_tensor_bilinear_out_of_bounds_is_zero():
    f = _linear_map()
    # t_x = u + 0.2: u = 3 gives 3.2 > W - 1 = 3, which the definition sets to 0 (not a partial blend)
    out = transform_tensor_bilinear(f, _matrix(1, 0, 0, 1, 0.2, 0), (4, 4))[0, :, :, 0]
    torch.testing.assert_close(out[:, :3], 10 * torch.arange(4.0)[:, None] + torch.tensor([0.2, 1.2, 2.2]))
    assert torch.all(out[:, 3] == 0)
    # t = u + 3: column 0 lands exactly on the last column (inside), the rest outside
    out = transform_tensor_bilinear(f, _matrix(1, 0, 0, 1, 3, 0), (4, 4))[0, :, :, 0]
    torch.testing.assert_close(out[:, 0], 10 * torch.arange(4.0) + 3)
    assert torch.all(out[:, 1:] == 0)


def test_transform_tensor_bilinear_taps_match_grid_sample_inside():
    """The explicit four-neighbour form against torch's grid_sample (align_corners=True maps -1/1 to pixel
    centres 0 and W-1) on a random feature map and a rotated matrix, wherever the sample lies inside the map."""
    gen = torch.Generator().manual_seed(5)
    feat = torch.rand(2, 12, 10, 3, generator=gen, dtype=torch.float64)
    theta = 0.4
    m = _matrix(1.5 * math.cos(theta), -1.3 * math.sin(theta), 1.5 * math.sin(theta), 1.3 * math.cos(theta), 1, -1)
    m = m.double().repeat(2, 1, 1)
    out = transform_tensor_bilinear_taps(feat.reshape(-1, 3), m[:, None], (12, 10), (8, 8)).reshape(2, 8, 8, 3)
    v, u = torch.meshgrid(torch.arange(8.0, dtype=torch.float64), torch.arange(8.0, dtype=torch.float64), indexing="ij")
    tx = m[0, 0, 0] * (u + 0.5) + m[0, 0, 1] * (v + 0.5) + m[0, 0, 3] - 0.5
    ty = m[0, 1, 0] * (u + 0.5) + m[0, 1, 1] * (v + 0.5) + m[0, 1, 3] - 0.5
    grid = torch.stack([2 * tx / 9 - 1, 2 * ty / 11 - 1], -1)[None].repeat(2, 1, 1, 1)
    ref = F.grid_sample(feat.permute(0, 3, 1, 2), grid, mode="bilinear", align_corners=True).permute(0, 2, 3, 1)
    inside = (tx >= 0) & (tx <= 9) & (ty >= 0) & (ty <= 11)
    assert 20 < int(inside.sum()) < 64  # the case has samples on both sides of the border
    torch.testing.assert_close(out[:, inside], ref[:, inside])
    assert torch.all(out[:, ~inside] == 0)


def test_transform_tensor_bilinear_fast_form_equals_taps():
    """The grid_sample form used at run time equals the explicit form, samples outside the map included, for
    several crops per sample."""
    gen = torch.Generator().manual_seed(9)
    rows = torch.rand(2 * 20 * 20, 5, generator=gen)
    m = torch.eye(4).repeat(2, 3, 1, 1)
    m[:, :, :2, :2] = torch.rand(2, 3, 2, 2, generator=gen) * 3 - 1.5
    m[:, :, :2, 3] = torch.rand(2, 3, 2, generator=gen) * 30 - 5
    fast = transform_tensor_bilinear_rows(rows, m, (20, 20), (7, 7))
    slow = transform_tensor_bilinear_taps(rows, m, (20, 20), (7, 7))
    assert bool((slow == 0).any()) and bool((slow != 0).any())
    torch.testing.assert_close(fast, slow, atol=1e-5, rtol=1e-5)


def test_transform_landmarks_uses_first_two_rows():
    m = _matrix(0, -2, 3, 0, 5, -1)
    m[0, 0, 2] = 100.0  # z column: multiplied by z = 0
    m[0, 2:, :] = 7.0  # rows 3-4 unused
    out = transform_landmarks(torch.tensor([[[1.0, 2.0], [0.0, 0.0]]]), m)
    torch.testing.assert_close(out, torch.tensor([[[1.0, 2.0], [5.0, -1.0]]]))


def test_merge_refinement_follows_mediapipe_tables():
    gen = torch.Generator().manual_seed(1)

    def rnd(*shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=gen) * 192

    out = AttentionOutputs(
        rnd(1, 468, 3), rnd(1, 80, 2), rnd(1, 71, 2), rnd(1, 71, 2), rnd(1, 5, 2), rnd(1, 5, 2), rnd(1)
    )
    merged = merge_refinement(out, *refinement_sources())[0].numpy()
    mesh = out.mesh[0].numpy()
    expected = np.concatenate([mesh, np.zeros((10, 3), np.float32)])
    for table, points in (
        (LIPS_TO_MESH, out.lips),
        (RIGHT_EYE_CONTOUR_TO_MESH, out.right_eye),
        (LEFT_EYE_CONTOUR_TO_MESH, out.left_eye),
    ):
        for k, idx in enumerate(table):
            expected[idx, :2] = points[0, k].numpy()
    expected[468:473, :2] = out.right_iris[0].numpy()
    expected[473:478, :2] = out.left_iris[0].numpy()
    expected[468:473, 2] = np.mean([mesh[i, 2] for i in RIGHT_EYE_CONTOUR_TO_MESH[:EYELID_POINTS]])
    expected[473:478, 2] = np.mean([mesh[i, 2] for i in LEFT_EYE_CONTOUR_TO_MESH[:EYELID_POINTS]])
    np.testing.assert_allclose(merged, expected, rtol=1e-6, atol=1e-4)


@pytest.fixture(scope="module")
def reference() -> dict[str, np.ndarray]:
    if not DATA.is_dir():
        pytest.skip(f"no shared test data at {DATA}")
    return dict(np.load(REFERENCE))


@pytest.fixture(scope="module")
def frames(reference: dict[str, np.ndarray]) -> list[tuple[str, np.ndarray]]:
    from bench.mediapipe_reference import test_frames

    got = test_frames()
    assert [n for n, _ in got] == list(reference["frame_names"])
    return got


def test_network_matches_mediapipe_runtime(reference, frames):
    """Our network vs MediaPipe's InferenceCalculator (TFLite + MediaPipe's custom ops) on the same crops."""
    from bench.mediapipe_reference import OUTPUT_NAMES, crop_checksum, reference_crops
    from models import detection as det
    from models.loading import load_model

    crops = reference_crops(frames)
    assert [k for k, _ in crops] == list(reference["net_frame_index"])
    assert [crop_checksum(c) for _, c in crops] == list(reference["net_crop_checksum"])
    net = load_model("attention_mesh", "cpu")
    x = torch.from_numpy(np.concatenate([det.to_input_tensor(c, 0.0, 1.0) for _, c in crops])).permute(0, 3, 1, 2)
    with torch.inference_mode():
        out = net(x)
    for name, tensor in zip(OUTPUT_NAMES, out, strict=True):
        ours = tensor.reshape(len(crops), -1).numpy()
        err = float(np.abs(ours - reference[f"net_{name}"]).max())
        assert err < NET_TOL_PX, (name, err)
    # mostly faces (2007_007763.jpg's best detection is not one, for MediaPipe too): outputs on real faces
    assert int((out.presence_logit > 2.0).sum()) >= len(crops) - 2


def test_end_to_end_matches_mediapipe_face_mesh(reference, frames):
    """Detection, ROI, crop, network and refinement vs face_mesh(static_image_mode=True, refine_landmarks=True):
    the same faces, every one of the 478 landmarks within E2E_TOL_PX."""
    from models import roi as roi_mod
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    pipe = AttentionPipeline(TorchBackend("cpu"), TorchAttentionBackend("cpu"))
    points, counts = reference["e2e_landmarks_px"], reference["e2e_faces"]
    start = np.concatenate([[0], np.cumsum(counts)])
    worst, errors = 0.0, []
    for k, (name, frame) in enumerate(frames):
        theirs = points[start[k] : start[k + 1]]
        ours = []
        for d in pipe.detect(frame):
            mesh = pipe.landmarks(frame, roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints))
            if mesh.presence >= 0.5:
                ours.append(mesh.landmarks)
        assert len(ours) == len(theirs), name
        for lm in ours:
            j = int(np.argmin(np.linalg.norm(theirs.mean(1) - lm[:, :2].mean(0), axis=1)))
            err = np.linalg.norm(lm[:, :2] - theirs[j], axis=1)
            worst = max(worst, float(err.max()))
            errors.append(err)
    assert len(errors) >= 20
    assert worst < E2E_TOL_PX, worst
    assert float(np.mean(np.concatenate(errors))) < 0.1


def test_tracking_matches_mediapipe_video_mode(reference):
    """The default face stage (attention mesh, tracking) through ``detect_for_video`` vs face_mesh in video mode
    (static_image_mode=False) on every frame of a bundled clip, compared every VIDEO_STRIDE-th frame."""
    import cv2

    from bench.mediapipe_reference import VIDEO_CLIP
    from dms.face import FaceStage, FaceStageConfig

    stage = FaceStage(FaceStageConfig(), device="cpu")
    cap = cv2.VideoCapture(str(VIDEO_CLIP))
    ours = []
    k = 0
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        result = stage.detect_for_video(frame, 40 * k)
        assert result.face_present and result.landmarks is not None
        ours.append(result.landmarks[:, :2])
        k += 1
    cap.release()
    idx = reference["video_frame_index"]
    assert len(ours) == 75 and idx[-1] < len(ours)
    err = np.linalg.norm(np.stack(ours)[idx] - reference["video_landmarks_px"], axis=2)
    assert float(err.max()) < E2E_TOL_PX, float(err.max())
