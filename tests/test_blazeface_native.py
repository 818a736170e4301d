"""The BlazeFace detector as one native operator (models/blazeface_native.py, ``hmvfas::blazeface``) against the
eager torch module it is packed from (the reference, itself checked against the TFLite model in
tests/test_models.py), on every kernel ISA level this CPU runs (``native.runnable_isas()``).

Tolerance: the native program sums every output in another order than oneDNN's stem and ATen's GEMMs (and with
FMA on the vector levels), so the outputs differ by float32 rounding only, which scales with the outputs'
magnitude: through 17 layers of 75- to 1152-term sums, float32's relative rounding of 6e-8 per operation adds up
to ~1e-5 of the output range (measured: at most 8.6e-6 of it, regressors and logits, on every level of this
machine: 1.3e-3 on logits reaching -161 on a blank input). ``REL_TOL`` (3e-5 of the range of the eager output)
leaves a 3x margin and still catches any wrong weight, tap or padding (those move outputs by 1e-2 of the range
and more)."""

from __future__ import annotations

from typing import cast

import numpy as np
import pytest
import torch

from models import blazeface as bf
from models import native
from models.blazeface_native import ALIGN, LANE, NativeBlazeFace, pack, padded
from models.loading import load_model
from models.path_choice import BLOCKS, NATIVE, TORCH
from tests.model_support import kernel_level

REL_TOL = 3e-5  # of the eager output's range
BOX_TOL_PX = 0.01  # frame px on a real face (regressors ~30 input px there: 1e-3 px, x5 to 640 px, x2 margin)
LEVELS = native.runnable_isas()


pytestmark = pytest.mark.usefixtures("native_loaded")  # tests/conftest.py


@pytest.fixture(scope="module")
def net() -> bf.BlazeFace:
    return cast(bf.BlazeFace, load_model("blazeface_short", "cpu"))


def _close(ours: torch.Tensor | np.ndarray, ref: torch.Tensor | np.ndarray, msg: str = "") -> None:
    a, b = np.asarray(ours), np.asarray(ref)
    np.testing.assert_allclose(a, b, rtol=0, atol=REL_TOL * float(np.abs(b).max()), err_msg=msg)


def _inputs(n: int, seed: int) -> torch.Tensor:
    """(N, 3, 128, 128) NHWC-strided inputs in [-1, 1]: smooth random images plus noise, the first one blank."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(n, 3, 8, 8, generator=g)
    x = torch.nn.functional.interpolate(low, size=(128, 128), mode="bilinear", align_corners=False)
    x = 2.0 * (x + 0.1 * torch.rand(n, 3, 128, 128, generator=g)) - 1.0
    x[0] = 0.0
    return x.clamp(-1, 1).contiguous(memory_format=torch.channels_last)


def test_channels_pad_to_the_lane():
    assert LANE == 8
    assert [padded(c) for c in (24, 28, 32, 36, 42, 88, 96)] == [24, 32, 32, 40, 48, 88, 96]


def test_native_detector_equals_eager_module(net: bf.BlazeFace, isa: str):
    x = _inputs(3, seed=3)
    with torch.inference_mode():
        ref_reg, ref_logits = net(x)
        reg, logits = NativeBlazeFace(net)(x)
    assert reg.shape == (3, bf.NUM_ANCHORS, bf.NUM_COORDS) and logits.shape == (3, bf.NUM_ANCHORS, 1)
    _close(reg, ref_reg)
    _close(logits, ref_logits)
    # the outputs really depend on the input: the samples differ well beyond the tolerance
    assert float((reg[1] - reg[2]).abs().max()) > 1.0 and float((logits[1] - logits[2]).abs().max()) > 0.1


def test_native_detector_is_batch_invariant(net: bf.BlazeFace, isa: str):
    """A sample's outputs are the same bits alone and in a batch of 5 or 16, on every level: every output is
    the kernels' own per-position sum in one fixed order."""
    x = _inputs(16, seed=11)
    nat = NativeBlazeFace(net)
    with torch.inference_mode():
        reg, logits = nat(x)
        five, five_logits = nat(x[:5])
        assert torch.equal(five, reg[:5]) and torch.equal(five_logits, logits[:5])
        for k in (0, 4, 15):
            alone, logit = nat(x[k : k + 1])
            assert torch.equal(alone[0], reg[k]) and torch.equal(logit[0], logits[k])


def test_levels_agree_and_differ(net: bf.BlazeFace):
    """Every level gives the best level's outputs up to float rounding, and the levels are different code."""
    x = _inputs(2, seed=7)
    nat = NativeBlazeFace(net)
    results = {}
    with torch.inference_mode():
        for level in LEVELS:
            with kernel_level(level):
                results[level] = nat(x)
    best = results[LEVELS[0]]
    for level in LEVELS[1:]:
        _close(results[level][0], best[0], level)
        _close(results[level][1], best[1], level)
    if len(LEVELS) > 1:
        assert any(not torch.equal(results[level][0], best[0]) for level in LEVELS[1:])


def test_detections_on_a_real_frame_match_the_eager_path(isa: str):
    """The bundled clip's first frames through the whole detector (MediaPipe's letterbox, the network, decode,
    weighted NMS) on the native and the eager (torch) path: the same faces, boxes and keypoints to float rounding."""
    import cv2

    from bench.mediapipe_reference import VIDEO_CLIP
    from models.attention import AttentionPipeline, TorchAttentionBackend
    from models.pipeline import TorchBackend

    if not VIDEO_CLIP.exists():
        pytest.skip(f"no clip {VIDEO_CLIP}")
    cap = cv2.VideoCapture(str(VIDEO_CLIP))
    frames = [cap.read()[1] for _ in range(3)]
    cap.release()
    backend = TorchBackend("cpu")
    assert backend.paths("blazeface_short") == (NATIVE, BLOCKS, TORCH) and backend.detector_path == NATIVE
    pipe = AttentionPipeline(backend, TorchAttentionBackend("cpu", native=False))
    ours = [pipe.detect(f) for f in frames]
    batched = pipe.detect_batch(frames)
    backend.use_path("blazeface_short", TORCH)
    theirs = [pipe.detect(f) for f in frames]
    for a, b, c in zip(ours, theirs, batched, strict=True):
        assert len(a) == len(b) == len(c) == 1  # one face per frame in this clip
        assert a[0].score > 0.9
        np.testing.assert_allclose(a[0].box_xyxy, b[0].box_xyxy, rtol=0, atol=BOX_TOL_PX)
        np.testing.assert_allclose(a[0].keypoints, b[0].keypoints, rtol=0, atol=BOX_TOL_PX)
        assert abs(a[0].score - b[0].score) < 1e-4
        np.testing.assert_array_equal(a[0].box_xyxy, c[0].box_xyxy)  # batched = frame by frame, bit for bit


def test_backend_paths_switch_what_runs():
    from models.pipeline import TorchBackend

    backend = TorchBackend("cpu")
    x = _inputs(2, seed=5).permute(0, 2, 3, 1).contiguous().numpy()
    out = {}
    for path in (NATIVE, BLOCKS, TORCH):
        backend.use_path("blazeface_short", path)
        assert backend.detector_path == path
        out[path] = backend.detector_batch(x)
    for path in (BLOCKS, TORCH):
        _close(out[NATIVE][0], out[path][0], path)
        _close(out[NATIVE][1], out[path][1], path)
    reg, logits = backend.detector(x[:1])
    assert reg.shape == (bf.NUM_ANCHORS, bf.NUM_COORDS) and logits.shape == (bf.NUM_ANCHORS,)
    assert backend.paths("facemesh") == (BLOCKS, TORCH)
    with pytest.raises(ValueError, match="not available"):
        backend.use_path("facemesh", NATIVE)
    plain = TorchBackend("cpu", native=False)
    assert plain.paths("blazeface_short") == (TORCH,) and plain.detector_path == TORCH
    with pytest.raises(ValueError, match="not available"):
        plain.use_path("blazeface_short", NATIVE)


def test_native_detector_rejects_bad_programs_and_inputs(net: bf.BlazeFace):
    weights, ints = pack(net)
    assert weights.dim() == 1 and weights.numel() % ALIGN == 0
    op = torch.ops.hmvfas.blazeface
    x = _inputs(1, seed=0)
    with pytest.raises(RuntimeError, match="program version"):
        op(x, weights, [99] + ints[1:])
    with pytest.raises(RuntimeError, match="channel lane"):
        op(x, weights, [ints[0], 4] + ints[2:])
    with pytest.raises(RuntimeError, match="too few weights"):
        op(x, weights[:-ALIGN], ints)
    with pytest.raises(RuntimeError, match="not consumed"):
        op(x, torch.cat((weights, torch.zeros(ALIGN))), ints)
    with pytest.raises(RuntimeError, match="not consumed"):
        op(x, weights, ints + [0])
    with pytest.raises(RuntimeError, match="block 0 does not fit"):
        op(x, weights, ints[:4] + [ints[4] + 8] + ints[5:])  # 32 input channels: not the stem's 24
    with pytest.raises(RuntimeError, match="float32 CPU"):
        op(x.double(), weights, ints)
    with pytest.raises(RuntimeError, match="one contiguous float32 CPU vector"):
        op(x, weights.double(), ints)
    with pytest.raises(RuntimeError, match=r"\(N, 3, 128, 128\)"):
        op(x[:, :, :64, :64], weights, ints)
