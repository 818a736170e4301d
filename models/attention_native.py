"""The attention mesh as one native operator: ``torch.ops.hmvfas.attention_mesh`` (models/csrc/face_ops.cpp)
runs the whole network of models/attention_mesh.py and the refinement merge of models/attention.py in one
dispatch, from a program packed here once from the eager module's weights.

On one core the eager network spends about a third of its time in per-operator Python and dispatch glue (~400
operators, many on 16x16 or smaller maps); the single call removes it, as TorchScript once did, without any
deprecated API. The eager ``RefinedAttentionMesh`` stays the reference and the fallback (no compiler, CUDA, or
``native_kernels = false``); both give the same landmarks up to float summation order
(tests/test_attention_native.py).

The program is a list of tensors and a list of ints that the C++ side reads in order (version 3; the ints start
with the version and the ``fused`` flag):

- stem: weight, bias, slope | pad before, pad after, stride;
- backbone: | block count, index of the block whose output the crops sample, that map's side; then each block;
- mesh head: | block count, blocks; reduce weight, bias, slope, weight as (K, O) | per-sample rows; the narrow
  block; mesh and face-flag convolutions (weight (O, P*C) in H, W, C order, bias, the weight as (P*C, O));
- crops: subsets (R, K), rotation landmarks left (R,), right (R,) | crop side;
- trunks: | count, stream blocks (S = R); branch channels (index_select of the trunks' columns); | S, count,
  stream blocks; heads: reduce weights (S, W, 32), bias, slope; | count, the narrow stream block; final weights
  (S, P*32, widest), bias (S, 1, widest);
- merge: sources (478,), eyelid indices (2, 16) | each stream's crop, point count, place in the x, y table.

A block is 6 tensors (depthwise taps (9, C), depthwise bias, 1x1 weight, 1x1 bias, PReLU slopes, the 1x1 weight
as (C, O)) and 5 ints
(size, stride, pad before, per-sample rows, accumulate); a stream block is 5 tensors (taps (9, S*C), bias,
(S, cin, cout) weights, bias, slopes) and 2 ints (size, stride).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from models import attention_mesh as am
from models.layers import BlazeBlock, FullFrameConv, native_positions, native_slope
from models.streams import StreamBlocks

PROGRAM_VERSION = 3
# the five sub-network streams (lips, right contour, right iris, left contour, left iris): their crops, point
# counts and their order in the refinement's x, y table (mesh, lips, right eye, left eye, right iris, left iris)
STREAM_REGIONS = (0, 1, 1, 2, 2)
STREAM_POINTS = (am.NUM_LIPS, am.NUM_EYE, am.NUM_IRIS, am.NUM_EYE, am.NUM_IRIS)
TABLE_ORDER = (0, 1, 3, 2, 4)


def _transposed(weight: torch.Tensor) -> torch.Tensor:
    """A 1x1 weight (O, K[, 1, 1]) as (K, O), the layout of the fused kernels' products."""
    return weight.detach().reshape(weight.shape[0], -1).t()


class _Packer:
    def __init__(self) -> None:
        self.tensors: list[torch.Tensor] = []
        self.ints: list[int] = []

    def t(self, *xs: torch.Tensor) -> None:
        self.tensors.extend(x.detach().contiguous() for x in xs)

    def i(self, *xs: int) -> None:
        self.ints.extend(int(x) for x in xs)

    def block(self, b: BlazeBlock) -> None:
        assert b.dw.conv.bias is not None and b.pw.bias is not None
        self.t(b.dw.tap_weight, b.dw.conv.bias, b.pw.weight, b.pw.bias, native_slope(b.act), _transposed(b.pw.weight))
        self.i(b.size, b.stride, b.dw.tf_pad[0], native_positions(b.pw.positions, b.pw.per_sample), b.accumulate)

    def blocks(self, blocks: nn.ModuleList | list[BlazeBlock]) -> None:
        self.i(len(blocks))
        for b in blocks:
            self.block(cast(BlazeBlock, b))

    def full_frame(self, conv: FullFrameConv) -> None:
        assert conv.bias is not None
        weight = conv.weight.permute(0, 2, 3, 1).reshape(conv.out_channels, -1)
        self.t(weight, conv.bias, weight.t())

    def stream_blocks(self, streams: StreamBlocks) -> None:
        self.i(len(streams.specs))
        for k, (_, _, stride, size) in enumerate(streams.specs):
            dw, taps, dw_b, pw, pw_b, slope = (getattr(streams, name) for name in streams._names[k])
            del dw
            self.t(taps, dw_b, pw, pw_b, slope)
            self.i(size, stride)


def pack(
    mesh: am.AttentionMesh, sources: torch.Tensor, lids: torch.Tensor, fused: bool = True
) -> tuple[list[torch.Tensor], list[int], list[float]]:
    """The program of ``mesh`` (CPU float32 weights) for ``torch.ops.hmvfas.attention_mesh``; ``fused``: the stem
    and the narrow blocks run on fused kernels (a direct 3x3 convolution, ``hmvfas::fused_blaze_block``),
    else on oneDNN's convolution and ``blaze_block`` (depthwise pass, ATen GEMM, activation pass). ``sources``,
    ``lids``: the refinement merge's tables (``models.attention.refinement_sources()``)."""
    p = _Packer()
    p.i(PROGRAM_VERSION, fused)
    stem = mesh.stem
    assert stem.conv.bias is not None
    p.t(stem.conv.weight, stem.conv.bias, mesh.stem_act.weight)
    p.i(stem.tf_pad[0], stem.tf_pad[1], stem.stride)
    p.i(len(mesh.backbone), am.FEATURE_BLOCKS - 1, am.FEATURE_SIZE)
    for b in mesh.backbone:
        p.block(cast(BlazeBlock, b))
    head = mesh.mesh_head
    p.blocks(head.blocks)
    assert head.reduce.bias is not None
    p.t(head.reduce.weight, head.reduce.bias, head.reduce_act.weight, _transposed(head.reduce.weight))
    p.i(native_positions(head.reduce.positions, head.reduce.per_sample))
    p.block(head.narrow)
    p.full_frame(head.out)
    p.full_frame(mesh.face_flag)
    p.t(mesh.subsets, mesh.rotation_left, mesh.rotation_right)
    p.i(am.CROP_SIZE)
    p.stream_blocks(mesh.stream_trunks)
    p.t(mesh.branch_channels)
    heads = mesh.stream_heads
    p.i(heads.streams)
    p.stream_blocks(mesh.stream_branches)
    p.t(heads.red_w, heads.red_b, heads.red_slope)
    p.stream_blocks(heads.narrow)
    p.t(heads.fin_w, heads.fin_b)
    p.t(sources, lids)
    p.i(*STREAM_REGIONS)
    p.i(*STREAM_POINTS)
    p.i(*TABLE_ORDER)
    return p.tensors, p.ints, [am.LANDMARK_TO_FEATURE, am.CROP_SCALE, am.SUBNET_POINT_SCALE]


class NativeAttentionMesh(nn.Module):
    """The refined attention mesh as one native call: (N, 3, 192, 192) RGB in [0, 1] -> (N, 478, 3) landmarks in
    crop px and the presence logits (N,), like ``RefinedAttentionMesh`` (models/attention.py, whose merge tables
    ``sources`` and ``lids`` it takes). The native library must be loaded (models/native.py); the weights are
    packed at construction (repack after changing ``mesh``)."""

    def __init__(self, mesh: am.AttentionMesh, sources: torch.Tensor, lids: torch.Tensor, fused: bool = True) -> None:
        super().__init__()
        if next(mesh.parameters()).device.type != "cpu":
            raise ValueError("the native attention mesh runs on the CPU only")
        self.params, self.ints, self.scalars = pack(mesh, sources, lids, fused)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.run(x)

    def run(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``forward`` without the nn.Module call machinery (hooks; a few us per frame)."""
        out: tuple[torch.Tensor, torch.Tensor] = torch.ops.hmvfas.attention_mesh(
            x, self.params, self.ints, self.scalars
        )
        return out
