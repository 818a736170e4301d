"""BlazeFace short range (MediaPipe face_detection_short_range.tflite) as a torch module.

Input: (N, 3, 128, 128) float32 RGB in [-1, 1] (channels_last memory is fastest on CPU).
Outputs, in the TFLite layout (anchors in NHWC order, 16x16x2 then 8x8x6 = 896):
``regressors`` (N, 896, 16): per anchor dx, dy, w, h and 6 keypoints (x, y), in 128-px input units;
``logits`` (N, 896, 1): face classification logits.
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from models.layers import BlazeBlock, Pointwise, SameConv2d, stem_rows

INPUT_SIZE = 128
NUM_ANCHORS = 896
NUM_COORDS = 16

# (cin, cout, stride, input size) of the 16 blocks after the 5x5/2 stem.
_BLOCKS: tuple[tuple[int, int, int, int], ...] = (
    (24, 24, 1, 64),
    (24, 28, 1, 64),
    (28, 32, 2, 64),
    (32, 36, 1, 32),
    (36, 42, 1, 32),
    (42, 48, 2, 32),
    (48, 56, 1, 16),
    (56, 64, 1, 16),
    (64, 72, 1, 16),
    (72, 80, 1, 16),
    (80, 88, 1, 16),
    (88, 96, 2, 16),
    (96, 96, 1, 8),
    (96, 96, 1, 8),
    (96, 96, 1, 8),
    (96, 96, 1, 8),
)
_HEAD_8_AFTER_BLOCK = 10  # the 16x16x88 feature map feeds the stride-8 heads


def _tfl(base: str, i: int) -> str:
    return base if i == 0 else f"{base}_{i}"


class BlazeFace(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.stem = SameConv2d(3, 24, 5, 2, INPUT_SIZE)
        self.stem_act = nn.ReLU(inplace=True)
        self.native = False  # native stem bias + ReLU (models.native.enable)
        # every block may overwrite its input except the one after the 16x16 map that the stride-8 heads read
        self.blocks = nn.ModuleList(
            BlazeBlock(ci, co, s, n, "relu", consume_input=i != _HEAD_8_AFTER_BLOCK + 1)
            for i, (ci, co, s, n) in enumerate(_BLOCKS)
        )
        self.classifier_8 = Pointwise(88, 2, 16 * 16)
        self.regressor_8 = Pointwise(88, 32, 16 * 16)
        self.classifier_16 = Pointwise(96, 6, 8 * 8)
        self.regressor_16 = Pointwise(96, 96, 8 * 8)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)
        h = stem_rows(self.stem, self.stem_act, x, self.native)  # (N*64*64, 24) NHWC rows from here on
        h8 = h
        for i, block in enumerate(self.blocks):
            h = cast(BlazeBlock, block).rows(h)
            if i == _HEAD_8_AFTER_BLOCK:
                h8 = h
        # heads on NHWC rows: anchor index = (y * W + x) * anchors_per_cell + a, as TFLite's NHWC reshape
        n = x.shape[0]
        c8 = self.classifier_8.rows(h8).reshape(n, -1, 1)
        r8 = self.regressor_8.rows(h8).reshape(n, -1, NUM_COORDS)
        c16 = self.classifier_16.rows(h).reshape(n, -1, 1)
        r16 = self.regressor_16.rows(h).reshape(n, -1, NUM_COORDS)
        return torch.cat((r8, r16), dim=1), torch.cat((c8, c16), dim=1)

    @staticmethod
    def tflite_names() -> dict[str, str]:
        """torch module path -> name of the TFLite op output whose weights it holds."""
        names = {"stem.conv": "conv2d"}
        for i in range(len(_BLOCKS)):
            names[f"blocks.{i}.dw.conv"] = _tfl("depthwise_conv2d", i)
            names[f"blocks.{i}.pw"] = f"conv2d_{i + 1}"
        names.update(
            classifier_8="classificator_8",
            regressor_8="regressor_8",
            classifier_16="classificator_16",
            regressor_16="regressor_16",
        )
        return names
