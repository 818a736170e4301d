"""bench/plain_nets.py: the plain-operator rebuilds that bench/bench_executorch.py exports compute the project's
networks (against the eager modules on torch's operators, an independent form: NHWC rows, fused streams,
per-sample products) and sample the attention crops as the definition's explicit bilinear taps do."""

from __future__ import annotations

import pytest
import torch

from bench.plain_nets import PlainAttentionMesh, PlainBlazeFace, crops_grid_sample
from models.attention import RefinedAttentionMesh
from models.loading import load_model
from models.mediapipe_ops import transform_tensor_bilinear_taps


@pytest.fixture(scope="module")
def mesh() -> torch.nn.Module:
    return load_model("attention_mesh")


def test_plain_attention_mesh_equals_eager_module(mesh: torch.nn.Module) -> None:
    x = torch.rand(2, 192, 192, 3, generator=torch.Generator().manual_seed(3))
    with torch.inference_mode():
        landmarks, logits = RefinedAttentionMesh(mesh).eval()(x.permute(0, 3, 1, 2))
        plain_landmarks, plain_logits = PlainAttentionMesh(mesh).eval()(x)
    assert plain_landmarks.shape == (2, 478, 3) and plain_logits.shape == (2,)
    # float summation order only: well under a thousandth of a 192-px crop pixel
    assert (plain_landmarks - landmarks).abs().max() < 1e-3
    assert (plain_logits - logits).abs().max() < 1e-3
    assert landmarks.abs().max() > 10  # not a trivially zero output


def test_plain_blazeface_equals_eager_module() -> None:
    net = load_model("blazeface_short")
    x = torch.rand(2, 128, 128, 3, generator=torch.Generator().manual_seed(4)) * 2 - 1
    with torch.inference_mode():
        regressors, logits = net(x.permute(0, 3, 1, 2))
        plain_regressors, plain_logits = PlainBlazeFace(net).eval()(x)
    assert plain_regressors.shape == (2, 896, 16) and plain_logits.shape == (2, 896, 1)
    assert (plain_regressors - regressors).abs().max() < 1e-3
    assert (plain_logits - logits).abs().max() < 1e-3


def test_crops_grid_sample_equals_explicit_bilinear_taps() -> None:
    g = torch.Generator().manual_seed(5)
    features = torch.rand(2, 4, 12, 12, generator=g)
    matrices = torch.eye(4).repeat(2, 3, 1, 1)
    matrices[..., :2, :2] *= 0.6  # scaled, shifted, one crop partly outside the map
    matrices[..., 0, 3] = torch.tensor([[1.0, 3.5, 9.0], [0.2, 5.0, -2.0]])
    matrices[..., 1, 3] = torch.tensor([[2.0, 0.5, 4.0], [7.0, 1.0, 3.0]])
    crops = crops_grid_sample(features, matrices, 8)  # (N*R, C, 8, 8)
    rows = features.permute(0, 2, 3, 1).reshape(-1, 4)
    taps = transform_tensor_bilinear_taps(rows, matrices, (12, 12), (8, 8))  # (N, 64, R, C)
    expected = taps.permute(0, 2, 3, 1).reshape(6, 4, 8, 8)
    assert torch.allclose(crops, expected, atol=1e-5)
    assert (expected == 0).any() and (expected != 0).any()  # the crop outside the map is zero there
