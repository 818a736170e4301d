"""The BlazeFace short-range detector as one native operator: ``torch.ops.hmvfas.blazeface``
(models/csrc/blazeface.cpp) runs the whole network of models/blazeface.py (the 5x5/2 stem, 16 BlazeBlocks, the
four 1x1 heads) in one dispatch, from a program packed here once from the eager module's weights.

The eager module on native blocks (the ``blocks`` path) spends most of its ~2.8 ms per frame on one core in
per-operator dispatch, oneDNN's stem and ATen's GEMMs on 24-96 channels; the one call runs every layer on
kernels written for these channel counts (models/csrc/detector.h). The channels are zero-padded to a multiple of
``LANE`` (8 floats: the vector of x86-64-v4 / v3 kernels, two of the portable one): 28 -> 32, 36 -> 40, 42 -> 48;
the padded weights, biases and taps are zero, so the padded channels stay zero and add nothing. The eager
``BlazeFace`` stays the reference and the fallback (no compiler, CUDA, ``native_kernels = false``); both give
the same outputs up to float summation order (tests/test_blazeface_native.py).

The program (version 1; the layout is documented in blazeface.cpp) is one float32 vector of weights (the arrays
one after another, each on a 64-byte boundary) and a list of ints, both read in order by the C++ side.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from models import blazeface as bf
from models.layers import BlazeBlock, Pointwise

PROGRAM_VERSION = 1
LANE = 8  # channel padding: hmvfas::kDetectorLane (models/csrc/detector.h)
ALIGN = 16  # floats: every array of the weight vector starts on a 64-byte boundary (kAlign in blazeface.cpp)
COORDS = bf.NUM_COORDS
STEM_CHANNELS = 24


def padded(c: int) -> int:
    """``c`` rounded up to the channel lane."""
    return -(-c // LANE) * LANE


def _pad2(x: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
    """A (r, c) matrix zero-padded to (rows, cols), contiguous float32."""
    return F.pad(x.detach().float(), (0, cols - x.shape[1], 0, rows - x.shape[0])).contiguous()


def _pad1(x: torch.Tensor, n: int) -> torch.Tensor:
    return F.pad(x.detach().float(), (0, n - x.shape[0])).contiguous()


def _head(regressor: Pointwise, classifier: Pointwise, anchors: int) -> tuple[torch.Tensor, torch.Tensor]:
    """One map's heads as one (cin, coutp) weight and bias: the regressors (anchors x 16) then the logits."""
    assert regressor.bias is not None and classifier.bias is not None
    weight = torch.cat((regressor.weight_t(), classifier.weight_t()), dim=1)
    bias = torch.cat((regressor.bias, classifier.bias))
    if weight.shape[1] != anchors * (COORDS + 1):
        raise ValueError(f"a head of {weight.shape[1]} columns does not fit {anchors} anchors")
    cout = padded(weight.shape[1])
    return _pad2(weight, weight.shape[0], cout), _pad1(bias, cout)


def flatten(arrays: list[torch.Tensor]) -> torch.Tensor:
    """The arrays one after another in one float32 vector, each zero-padded to a multiple of ``ALIGN`` values."""
    parts = [F.pad(a.detach().float().reshape(-1), (0, -a.numel() % ALIGN)) for a in arrays]
    return torch.cat(parts).contiguous()


def pack(net: bf.BlazeFace) -> tuple[torch.Tensor, list[int]]:
    """The program of ``net`` (CPU float32 weights) for ``torch.ops.hmvfas.blazeface``: weights, ints."""
    tensors: list[torch.Tensor] = []
    ints: list[int] = [PROGRAM_VERSION, LANE, bf.INPUT_SIZE]
    stem = net.stem.conv
    assert stem.bias is not None
    if tuple(stem.weight.shape) != (STEM_CHANNELS, 3, 5, 5) or net.stem.tf_pad[0] != 1 or net.stem.stride != 2:
        raise ValueError("the native detector expects BlazeFace's 5x5/2 stem to 24 channels")
    # (out, c, ki, kj) -> (ki, kj, c) x out
    tensors += [stem.weight.detach().permute(2, 3, 1, 0).reshape(75, STEM_CHANNELS).contiguous(), stem.bias.detach()]
    ints.append(len(net.blocks))
    for module in net.blocks:
        b = cast(BlazeBlock, module)
        if not isinstance(b.act, nn.ReLU):
            raise ValueError("the native detector's blocks end in ReLU")
        assert b.dw.conv.bias is not None and b.pw.bias is not None
        cinp, coutp = padded(b.cin), padded(b.cout)
        tensors += [
            _pad2(b.dw.tap_weight, 9, cinp),
            _pad1(b.dw.conv.bias, cinp),
            _pad2(b.pw.weight_t(), cinp, coutp),
            _pad1(b.pw.bias, coutp),
        ]
        ints += [b.cin, cinp, coutp, b.size, b.stride, b.dw.tf_pad[0]]
    heads = (
        (bf._HEAD_8_AFTER_BLOCK, net.regressor_8, net.classifier_8),
        (len(net.blocks) - 1, net.regressor_16, net.classifier_16),
    )
    ints.append(len(heads))
    first = 0
    for after, regressor, classifier in heads:
        anchors = classifier.out_channels
        weight, bias = _head(regressor, classifier, anchors)
        side = cast(BlazeBlock, net.blocks[after]).out_size
        ints += [after, regressor.in_channels, anchors, first]
        tensors += [weight, bias]
        first += side * side * anchors
    if first != bf.NUM_ANCHORS:
        raise ValueError(f"the heads give {first} anchors, not {bf.NUM_ANCHORS}")
    return flatten(tensors), ints


class NativeBlazeFace(nn.Module):
    """BlazeFace short range as one native call: (N, 3, 128, 128) RGB in [-1, 1] -> regressors (N, 896, 16) and
    logits (N, 896, 1), like ``BlazeFace``. The native library must be loaded (models/native.py); the weights are
    packed at construction (repack after changing ``net``)."""

    def __init__(self, net: bf.BlazeFace) -> None:
        super().__init__()
        if next(net.parameters()).device.type != "cpu":
            raise ValueError("the native detector runs on the CPU only")
        self.weights, self.ints = pack(net)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.run(x)

    def run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` without the nn.Module call machinery."""
        out: tuple[torch.Tensor, torch.Tensor] = torch.ops.hmvfas.blazeface(x, self.weights, self.ints)
        return out
