"""FaceMesh (MediaPipe face_landmark.tflite, 468 points) as a torch module.

Input: (N, 3, 192, 192) float32 RGB in [0, 1], an upright square crop around the face.
Outputs: ``landmarks`` (N, 1404) = 468 x (x, y, z) in 192-px crop pixels (z relative depth, same scale as x);
``presence_logit`` (N, 1): face-presence logit (sigmoid gives the probability that the crop holds a face).
"""

from __future__ import annotations

from typing import cast

import torch
from torch import nn

from models.layers import BlazeBlock, FullFrameConv, Pointwise, SameConv2d, linear_act, stem_rows

INPUT_SIZE = 192
NUM_LANDMARKS = 468

# (cin, cout, stride, input size) of the 14 backbone blocks after the 3x3/2 stem.
_BACKBONE: tuple[tuple[int, int, int, int], ...] = (
    (16, 16, 1, 96),
    (16, 16, 1, 96),
    (16, 32, 2, 96),
    (32, 32, 1, 48),
    (32, 32, 1, 48),
    (32, 64, 2, 48),
    (64, 64, 1, 24),
    (64, 64, 1, 24),
    (64, 128, 2, 24),
    (128, 128, 1, 12),
    (128, 128, 1, 12),
    (128, 128, 2, 12),
    (128, 128, 1, 6),
    (128, 128, 1, 6),
)


def _tfl(base: str, i: int) -> str:
    return base if i == 0 else f"{base}_{i}"


class _Head(nn.Module):
    """Blocks at 6x6 -> 3x3 (first strided), 1x1 to 32 + PReLU, a 32-channel block, 3x3 VALID conv."""

    def __init__(self, num_wide_blocks: int, out: int) -> None:
        super().__init__()
        # the first wide block reads the backbone output that both heads share: it must not overwrite it
        self.wide = nn.ModuleList(
            BlazeBlock(128, 128, 2 if i == 0 else 1, 6 if i == 0 else 3, "prelu", consume_input=i > 0)
            for i in range(num_wide_blocks)
        )
        self.reduce = Pointwise(128, 32, 9)  # on the 3x3 map
        self.reduce_act = nn.PReLU(32)
        self.narrow = BlazeBlock(32, 32, 1, 3, "prelu", consume_input=True)
        self.out = FullFrameConv(32, out, 3)
        self.native = False  # native bias + PReLU after the reduce step (models.native.enable)

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        """(N*6*6, 128) NHWC rows -> (N, out)."""
        for block in self.wide:
            rows = cast(BlazeBlock, block).rows(rows)
        reduced = linear_act(self.reduce, rows, self.reduce_act, self.native and rows.device.type == "cpu")
        return self.out.rows(self.narrow.rows(reduced))


class FaceMesh(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.stem = SameConv2d(3, 16, 3, 2, INPUT_SIZE)
        self.stem_act = nn.PReLU(16)
        self.backbone = nn.ModuleList(
            BlazeBlock(ci, co, s, n, "prelu", consume_input=True) for ci, co, s, n in _BACKBONE
        )
        self.landmark_head = _Head(3, 3 * NUM_LANDMARKS)
        self.presence_head = _Head(1, 1)
        self.native = False  # native stem bias + PReLU (models.native.enable)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x.contiguous(memory_format=torch.channels_last)
        h = stem_rows(self.stem, self.stem_act, x, self.native)  # (N*96*96, 16) NHWC rows from here on
        for block in self.backbone:
            h = cast(BlazeBlock, block).rows(h)
        return self.landmark_head(h), self.presence_head(h)

    @staticmethod
    def tflite_names() -> dict[str, str]:
        """torch module path -> name of the TFLite op output whose weights it holds."""
        names = {"stem.conv": "conv2d", "stem_act": "p_re_lu"}
        for i in range(len(_BACKBONE)):
            names[f"backbone.{i}.dw.conv"] = _tfl("depthwise_conv2d", i)
            names[f"backbone.{i}.pw"] = f"conv2d_{i + 1}"
            names[f"backbone.{i}.act"] = f"p_re_lu_{i + 1}"
        # landmark head: dw14..16/conv15..17/prelu15..17, conv18/prelu18, dw17/conv19/prelu19, conv20
        for j in range(3):
            names[f"landmark_head.wide.{j}.dw.conv"] = f"depthwise_conv2d_{14 + j}"
            names[f"landmark_head.wide.{j}.pw"] = f"conv2d_{15 + j}"
            names[f"landmark_head.wide.{j}.act"] = f"p_re_lu_{15 + j}"
        names.update(
            {
                "landmark_head.reduce": "conv2d_18",
                "landmark_head.reduce_act": "p_re_lu_18",
                "landmark_head.narrow.dw.conv": "depthwise_conv2d_17",
                "landmark_head.narrow.pw": "conv2d_19",
                "landmark_head.narrow.act": "p_re_lu_19",
                "landmark_head.out": "conv2d_20",
            }
        )
        # presence head: dw22/conv27/prelu25, conv28/prelu26, dw23/conv29/prelu27, conv30
        names.update(
            {
                "presence_head.wide.0.dw.conv": "depthwise_conv2d_22",
                "presence_head.wide.0.pw": "conv2d_27",
                "presence_head.wide.0.act": "p_re_lu_25",
                "presence_head.reduce": "conv2d_28",
                "presence_head.reduce_act": "p_re_lu_26",
                "presence_head.narrow.dw.conv": "depthwise_conv2d_23",
                "presence_head.narrow.pw": "conv2d_29",
                "presence_head.narrow.act": "p_re_lu_27",
                "presence_head.out": "conv2d_30",
            }
        )
        return names
