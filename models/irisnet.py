"""MediaPipe's iris landmark model (iris_landmark.tflite) as a torch module.

Input: (N, 3, 64, 64) float32 RGB in [0, 1], a square crop around one eye (brow included) with the eye's outer
corner on the left (MediaPipe flips the crop of the other eye horizontally).
Outputs: ``contours`` (N, 213) = 71 x (x, y, z) eye-contour and brow points, ``iris`` (N, 15) = 5 x (x, y, z)
iris points (centre, then four on the iris rim); x, y in 64-px crop pixels, z relative depth scaled like x.

The TFLite graph (checked op by op with the ``tflite`` package: CONV_2D 55, PRELU 53, DEPTHWISE_CONV_2D 26,
ADD 26, MAX_POOL_2D 6, PAD 1, RESHAPE 2) is a 3x3/2 stem (64 -> 32 px, 64 channels) followed by residual
bottleneck blocks: 1x1 reduce + PReLU, depthwise 3x3 'SAME', 1x1 expand, + skip, PReLU. A down-sampling block
replaces the 1x1 reduce with a 2x2/2 VALID convolution and its skip is a 2x2/2 max-pool (zero-padded in
channels when the block widens). Trunk: 4 blocks at 32 px (64 ch), down to 16 px (128 ch), 4 blocks, down to
8 px; then two identical branches (contours, iris), each 2 blocks, down, 2 blocks, down (2 px), 2 blocks and a
2x2 VALID convolution to the output vector.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import torch
from torch import nn

from models.layers import (
    FullFrameConv,
    Pointwise,
    RowLayer,
    SameConv2d,
    drop_native_args_on_load,
    linear_act,
    native_positions,
    per_sample_gemm,
    residual_act,
    sample_product,
    stem_rows,
)

INPUT_SIZE = 64
NUM_CONTOUR_POINTS = 71
NUM_IRIS_POINTS = 5


class SpaceToDepthConv(nn.Conv2d):
    """A 2x2/2 VALID convolution evaluated on NHWC rows as one matrix product over the 2x2 neighbourhoods
    (per sample when the ``positions`` output positions per sample are few: ``models.layers.per_sample_gemm``)."""

    def __init__(self, cin: int, cout: int, positions: int | None = None) -> None:
        super().__init__(cin, cout, 2, 2)
        self.positions = positions
        self.per_sample = per_sample_gemm(positions, cout)

    def rows(self, blocks: torch.Tensor) -> torch.Tensor:
        """(M, 2, 2, C) neighbourhoods (kh, kw, c order) -> (M, O) rows."""
        assert self.bias is not None
        return self.product(blocks).add_(self.bias)

    def product(self, blocks: torch.Tensor) -> torch.Tensor:
        """``rows`` without the bias."""
        weight = self.weight.permute(0, 2, 3, 1).reshape(self.out_channels, -1)
        flat = blocks.reshape(blocks.shape[0], -1)
        if self.per_sample and self.positions is not None:
            return sample_product(flat, weight.t(), self.positions)
        return torch.mm(flat, weight.t())


def _neighbourhoods(rows: torch.Tensor, size: int, channels: int) -> torch.Tensor:
    """(N*size*size, C) NHWC rows -> (N*(size/2)^2, 2, 2, C): the 2x2/2 windows in output raster order."""
    half = size // 2
    x = rows.view(-1, half, 2, half, 2, channels).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, 2, 2, channels)


class IrisBlock(nn.Module):
    """Residual bottleneck on (N*size*size, cin) NHWC rows with the spatial size fixed at construction.

    ``down``: the reduce step is a 2x2/2 convolution and the skip a 2x2/2 max-pool, so the output has
    (size/2)^2 positions per sample; ``cout > cin`` zero-pads the skip in channels (TFLite PAD).

    ``consume_input``: the block may overwrite its input rows (see ``models.layers.BlazeBlock``); with
    cin == cout the expand step then adds into the skip in place. A down-sampling block's skip is a fresh
    max-pool, always added into in place."""

    def __init__(self, cin: int, mid: int, cout: int, size: int, down: bool, consume_input: bool = False) -> None:
        super().__init__()
        if cout < cin or (down and size % 2):
            raise ValueError(f"unsupported iris block {cin}->{mid}->{cout} size {size} down {down}")
        self.cin, self.mid, self.cout, self.size, self.down = cin, mid, cout, size, down
        self.out_size = size // 2 if down else size
        self.reduce: nn.Module = (
            SpaceToDepthConv(cin, mid, self.out_size**2) if down else Pointwise(cin, mid, size * size)
        )
        self.reduce_act = nn.PReLU(mid)
        self.dw = SameConv2d(mid, mid, 3, 1, self.out_size, groups=mid)
        self.expand = Pointwise(mid, cout, self.out_size**2)
        self.act = nn.PReLU(cout)
        self.accumulate = cin == cout and (down or consume_input)
        self.native = False  # the fused native block (models.native.enable switches it on for CPU)
        self._native_args: tuple[object, ...] | None = None
        drop_native_args_on_load(self)

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> IrisBlock:
        self._native_args = None  # moved or cast: the cached tensors are stale
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call,no-any-return]

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        native = self.native and rows.device.type == "cpu"
        if native and self.dw.native:
            args = self._native_args
            if args is None:
                reduce_layer = cast(SpaceToDepthConv | Pointwise, self.reduce)
                args = self._native_args = (
                    reduce_layer.weight,
                    reduce_layer.bias,
                    self.reduce_act.weight,
                    self.dw.tap_weight,
                    self.dw.conv.bias,
                    self.expand.weight,
                    self.expand.bias,
                    self.act.weight,
                    self.size,
                    self.down,
                    native_positions(reduce_layer.positions, reduce_layer.per_sample),
                    native_positions(self.expand.positions, self.expand.per_sample),
                    self.accumulate,
                )
            out: torch.Tensor = torch.ops.hmvfas.iris_block(rows, *args)
            return out
        reduce = cast(RowLayer, self.reduce)
        if self.down:
            windows = _neighbourhoods(rows, self.size, self.cin)
            h = linear_act(reduce, windows, self.reduce_act, native)
            skip = windows.amax(dim=(1, 2))
        else:
            h = linear_act(reduce, rows, self.reduce_act, native)
            skip = rows
        return residual_act(self.expand, self.dw.rows(h), skip, self.cin, self.act, self.accumulate, native)


# (cin, mid, cout, input size, down) of the trunk blocks after the stem, and of each of the two branches.
_TRUNK: tuple[tuple[int, int, int, int, bool], ...] = (
    *((64, 32, 64, 32, False),) * 4,
    (64, 64, 128, 32, True),
    *((128, 64, 128, 16, False),) * 4,
    (128, 64, 128, 16, True),
)
_BRANCH: tuple[tuple[int, int, int, int, bool], ...] = (
    (128, 64, 128, 8, False),
    (128, 64, 128, 8, False),
    (128, 64, 128, 8, True),
    (128, 64, 128, 4, False),
    (128, 64, 128, 4, False),
    (128, 64, 128, 4, True),
    (128, 64, 128, 2, False),
    (128, 64, 128, 2, False),
)


class _Branch(nn.Module):
    def __init__(self, out: int) -> None:
        super().__init__()
        # the first block reads the trunk output that both branches share: it must not overwrite it
        self.blocks = nn.ModuleList(IrisBlock(*spec, consume_input=i > 0) for i, spec in enumerate(_BRANCH))
        self.out = FullFrameConv(128, out, 2)

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        """(N*8*8, 128) NHWC rows -> (N, out)."""
        for block in self.blocks:
            rows = cast(IrisBlock, block).rows(rows)
        return self.out.rows(rows)


class IrisLandmarkNet(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.stem = SameConv2d(3, 64, 3, 2, INPUT_SIZE)
        self.stem_act = nn.PReLU(64)
        self.trunk = nn.ModuleList(IrisBlock(*spec, consume_input=True) for spec in _TRUNK)
        self.contour_branch = _Branch(3 * NUM_CONTOUR_POINTS)
        self.iris_branch = _Branch(3 * NUM_IRIS_POINTS)
        self.native = False  # native stem bias + PReLU (models.native.enable)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)
        h = stem_rows(self.stem, self.stem_act, x, self.native)  # (N*32*32, 64) NHWC rows from here on
        for block in self.trunk:
            h = cast(IrisBlock, block).rows(h)
        return self.contour_branch(h), self.iris_branch(h)

    @staticmethod
    def tflite_names() -> dict[str, str]:
        """torch module path -> name of the TFLite op output whose weights it holds.

        Every block holds two convolutions, two PReLUs and one depthwise layer, numbered consecutively in
        TFLite's order: trunk conv2d_1..20 / depthwise 0..9, contour branch conv2d_21..36 / depthwise 10..17,
        iris branch conv2d_37..52 / depthwise 18..25."""
        names = {
            "stem.conv": "conv2d",
            "stem_act": "p_re_lu",
            "contour_branch.out": "conv_eyes_contours_and_brows",
            "iris_branch.out": "conv_iris",
        }
        conv, dw = 1, 0
        groups = [("trunk", len(_TRUNK)), ("contour_branch.blocks", len(_BRANCH)), ("iris_branch.blocks", len(_BRANCH))]
        for prefix, count in groups:
            for i in range(count):
                names[f"{prefix}.{i}.reduce"] = f"conv2d_{conv}"
                names[f"{prefix}.{i}.reduce_act"] = f"p_re_lu_{conv}"
                names[f"{prefix}.{i}.dw.conv"] = f"depthwise_conv2d_{dw}" if dw else "depthwise_conv2d"
                names[f"{prefix}.{i}.expand"] = f"conv2d_{conv + 1}"
                names[f"{prefix}.{i}.act"] = f"p_re_lu_{conv + 1}"
                conv, dw = conv + 2, dw + 1
        return names
