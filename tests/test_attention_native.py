"""The attention mesh as one native operator (models/attention_native.py, ``hmvfas::attention_mesh``) against the
eager torch module it is packed from (the reference, itself checked against MediaPipe in
tests/test_attention_mesh.py) and against MediaPipe's recorded face_mesh landmarks, and the fused per-row
BlazeBlock against the unfused native block: each on every kernel ISA level this CPU runs
(``native.runnable_isas()``: x86-64-v4, x86-64-v3 and the portable baseline on an AVX-512 machine)."""

from __future__ import annotations

from pathlib import Path
from typing import cast

import numpy as np
import pytest
import torch

from models import native
from models.attention import RefinedAttentionMesh, TorchAttentionBackend, refinement_sources
from models.attention_mesh import AttentionMesh
from models.attention_native import NativeAttentionMesh, pack
from models.layers import native_positions, native_slope
from models.loading import load_model
from tests.model_support import kernel_level, random_blaze_block

LANDMARK_TOL_PX = 1e-3  # crop px (0-192): float summation order only
LOGIT_TOL = 1e-4
E2E_TOL_PX = 0.5  # vs MediaPipe's face_mesh, frame px (tests/test_attention_mesh.py)
REFERENCE = Path(__file__).resolve().parent / "data" / "attention_mesh_reference.npz"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
LEVELS = native.runnable_isas()


pytestmark = pytest.mark.usefixtures("native_loaded")  # tests/conftest.py


@pytest.fixture(scope="module")
def mesh() -> AttentionMesh:
    return cast(AttentionMesh, load_model("attention_mesh", "cpu"))


def _inputs(n: int, seed: int) -> torch.Tensor:
    """(N, 3, 192, 192) NHWC-strided inputs: smooth random images (a random mesh lands its crops anywhere,
    partly outside the feature map too) plus a blank one."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(n, 3, 12, 12, generator=g)
    x = torch.nn.functional.interpolate(low, size=(192, 192), mode="bilinear", align_corners=False)
    x = x + 0.05 * torch.rand(n, 3, 192, 192, generator=g)
    x[0] = 0.0
    return x.clamp(0, 1).contiguous(memory_format=torch.channels_last)


@pytest.mark.parametrize("fused", [True, False])
def test_native_mesh_equals_eager_module(mesh: AttentionMesh, fused: bool, isa: str):
    x = _inputs(4, seed=3)
    with torch.inference_mode():
        ref_landmarks, ref_logits = RefinedAttentionMesh(mesh).eval()(x)
        landmarks, logits = NativeAttentionMesh(mesh, *refinement_sources(), fused=fused)(x)
    assert landmarks.shape == (4, 478, 3) and logits.shape == (4,)
    torch.testing.assert_close(landmarks, ref_landmarks, rtol=0, atol=LANDMARK_TOL_PX)
    torch.testing.assert_close(logits, ref_logits, rtol=0, atol=LOGIT_TOL)
    # the crops really moved with the mesh: sub-network points differ between the samples
    assert float((landmarks[1, 468:] - landmarks[2, 468:]).abs().max()) > 1.0


def test_native_mesh_on_a_real_face_equals_eager(mesh: AttentionMesh, isa: str):
    """A real face crop (the bundled clip's first frame through the default stage's ROI): a face with the eye
    and lip crops where the eager module puts them."""
    import cv2

    from bench.mediapipe_reference import VIDEO_CLIP
    from dms.face import FaceStage, FaceStageConfig
    from models import detection as det
    from models import roi as roi_mod

    if not VIDEO_CLIP.exists():
        pytest.skip(f"no clip {VIDEO_CLIP}")
    cap = cv2.VideoCapture(str(VIDEO_CLIP))
    ok, frame = cap.read()
    cap.release()
    assert ok
    stage = FaceStage(FaceStageConfig(), device="cpu")
    d = stage.pipeline.detect(frame)[0]
    patch = roi_mod.crop_mediapipe(frame, roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints))
    x = torch.from_numpy(det.to_input_tensor(patch, 0.0, 1.0)).permute(0, 3, 1, 2)
    with torch.inference_mode():
        ref_landmarks, ref_logits = RefinedAttentionMesh(mesh).eval()(x)
        landmarks, logits = NativeAttentionMesh(mesh, *refinement_sources())(x)
    assert float(ref_logits[0]) > 2.0  # a face
    torch.testing.assert_close(landmarks, ref_landmarks, rtol=0, atol=LANDMARK_TOL_PX)
    torch.testing.assert_close(logits, ref_logits, rtol=0, atol=LOGIT_TOL)


def test_native_mesh_is_batch_invariant(mesh: AttentionMesh, isa: str):
    """A sample's outputs are the same bits alone and in a batch of 5 or 16 (the batched face stage relies on
    it), on every level: each product is the kernels' own per-row sum in one fixed order or a per-sample call."""
    x = _inputs(16, seed=11)
    net = NativeAttentionMesh(mesh, *refinement_sources())
    with torch.inference_mode():
        landmarks, logits = net(x)
        five, five_logits = net(x[:5])
        assert torch.equal(five, landmarks[:5]) and torch.equal(five_logits, logits[:5])
        for k in (1, 4, 15):
            alone, logit = net(x[k : k + 1])
            assert torch.equal(alone[0], landmarks[k]) and torch.equal(logit[0], logits[k])


def test_native_mesh_same_bits_on_one_thread_and_two(mesh: AttentionMesh, isa: str):
    """One thread and two (the rows of every layer spread over the threads) give the same bits, alone and in a
    batch: each row is the same call on the same inputs whichever thread runs it, and no per-thread buffer (the
    fused blocks' depthwise scratch, kept per thread between calls) carries anything from one row to the next."""
    x = _inputs(3, seed=5)
    net = NativeAttentionMesh(mesh, *refinement_sources())
    before = torch.get_num_threads()
    out = {}
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            with torch.inference_mode():
                out[threads] = (net(x), net(x[1:2]))
    finally:
        torch.set_num_threads(before)
    (one, one_alone), (two, two_alone) = out[1], out[2]
    assert torch.equal(one[0], two[0]) and torch.equal(one[1], two[1])
    assert torch.equal(one_alone[0], two_alone[0]) and torch.equal(one_alone[0][0], one[0][1])


def test_levels_agree_within_float_tolerance(mesh: AttentionMesh):
    """Every level this CPU runs gives the landmarks of the best one up to float summation order (FMA or not,
    8 or 16 lanes), and the levels are really different code (not all the same bits)."""
    x = _inputs(4, seed=7)
    net = NativeAttentionMesh(mesh, *refinement_sources())
    results = {}
    with torch.inference_mode():
        for level in LEVELS:
            with kernel_level(level):
                results[level] = net(x)
    best_landmarks, best_logits = results[LEVELS[0]]
    for level in LEVELS[1:]:
        landmarks, logits = results[level]
        torch.testing.assert_close(landmarks, best_landmarks, rtol=0, atol=LANDMARK_TOL_PX, msg=level)
        torch.testing.assert_close(logits, best_logits, rtol=0, atol=LOGIT_TOL, msg=level)
    if len(LEVELS) > 1:
        assert any(not torch.equal(results[level][0], best_landmarks) for level in LEVELS[1:])


def test_native_mesh_matches_mediapipe_face_mesh(isa: str):
    """Detection, ROI, crop, the native mesh and refinement vs MediaPipe's recorded face_mesh landmarks
    (static_image_mode, refine_landmarks; tests/test_attention_mesh.py's end-to-end tolerance) on every level."""
    from bench.mediapipe_reference import test_frames
    from models import roi as roi_mod
    from models.attention import AttentionPipeline
    from models.pipeline import TorchBackend

    if not DATA.is_dir():
        pytest.skip(f"no shared test data at {DATA}")
    reference = dict(np.load(REFERENCE))
    backend = TorchAttentionBackend("cpu")
    assert isinstance(backend.net, NativeAttentionMesh)
    pipe = AttentionPipeline(TorchBackend("cpu"), backend)
    points, counts = reference["e2e_landmarks_px"], reference["e2e_faces"]
    start = np.concatenate([[0], np.cumsum(counts)])
    worst, faces = 0.0, 0
    for k, (name, frame) in enumerate(test_frames()):
        theirs = points[start[k] : start[k + 1]]
        ours = [
            mesh.landmarks
            for d in pipe.detect(frame)
            if (mesh := pipe.landmarks(frame, roi_mod.roi_from_keypoints(d.box_xyxy, d.keypoints))).presence >= 0.5
        ]
        assert len(ours) == len(theirs), name
        for lm in ours:
            j = int(np.argmin(np.linalg.norm(theirs.mean(1) - lm[:, :2].mean(0), axis=1)))
            worst = max(worst, float(np.linalg.norm(lm[:, :2] - theirs[j], axis=1).max()))
            faces += 1
    assert faces >= 20
    assert worst < E2E_TOL_PX, worst


def test_native_mesh_rejects_bad_programs_and_inputs(mesh: AttentionMesh):
    params, ints, scalars = pack(mesh, *refinement_sources())
    op = torch.ops.hmvfas.attention_mesh
    x = _inputs(1, seed=0)
    with pytest.raises(RuntimeError, match="program version"):
        op(x, params, [99] + ints[1:], scalars)
    with pytest.raises(RuntimeError, match="too few tensors"):
        op(x, params[:-3], ints, scalars)
    with pytest.raises(RuntimeError, match="not consumed"):
        op(x, params, ints + [0], scalars)
    with pytest.raises(RuntimeError, match="float32"):
        op(x.double(), params, ints, scalars)


def test_backend_uses_the_native_mesh_on_cpu_and_eager_without_it(isa: str):
    fast = TorchAttentionBackend("cpu")
    assert fast.native_status.available and isinstance(fast.net, NativeAttentionMesh)
    plain = TorchAttentionBackend("cpu", native=False)
    assert isinstance(plain.net, RefinedAttentionMesh)
    x = _inputs(2, seed=5).permute(0, 2, 3, 1).contiguous().numpy()
    a, la = fast.attention_mesh(x)
    b, lb = plain.attention_mesh(x)
    np.testing.assert_allclose(a, b, rtol=0, atol=LANDMARK_TOL_PX)
    np.testing.assert_allclose(la, lb, rtol=0, atol=LOGIT_TOL)


@pytest.mark.parametrize(
    ("cin", "cout", "stride", "size"),
    [
        (16, 16, 1, 12),
        (16, 32, 2, 12),
        (32, 32, 1, 5),
        (32, 32, 1, 1),
        (32, 64, 2, 8),
        (64, 64, 1, 7),
        (16, 16, 1, 96),
        (64, 128, 2, 24),
        (128, 128, 1, 6),
        (128, 128, 2, 6),
    ],
)
def test_fused_block_equals_native_block(cin: int, cout: int, stride: int, size: int, isa: str):
    block = random_blaze_block(cin, cout, stride, size, "prelu", False, seed=cin + cout + size)
    assert block.dw.conv.bias is not None and block.pw.bias is not None
    args = (block.dw.tap_weight, block.dw.conv.bias, block.pw.weight, block.pw.bias, native_slope(block.act))
    geometry = (size, stride, block.dw.tf_pad[0])
    x = torch.randn(2 * size * size, cin, generator=torch.Generator().manual_seed(size))
    kept = x.clone()
    positions = native_positions(block.pw.positions, block.pw.per_sample)
    with torch.inference_mode():
        expected = torch.ops.hmvfas.blaze_block(x.clone(), *args, *geometry, positions, False)
        fused = torch.ops.hmvfas.fused_blaze_block(x, *args, *geometry)
    assert torch.equal(x, kept)  # the input is never written
    torch.testing.assert_close(fused, expected, rtol=1e-5, atol=1e-5)


def test_fused_block_rejects_channels_without_a_fused_form():
    block = random_blaze_block(24, 28, 1, 6, "prelu", False, seed=1)
    assert block.dw.conv.bias is not None and block.pw.bias is not None
    args = (block.dw.tap_weight, block.dw.conv.bias, block.pw.weight, block.pw.bias, native_slope(block.act))
    with pytest.raises(RuntimeError, match="no fused form"):
        torch.ops.hmvfas.fused_blaze_block(torch.randn(36, 24), *args, 6, 1, 1)
