"""Building blocks shared by the BlazeFace and FaceMesh ports: TFLite-'SAME' padded convolutions and the
residual "BlazeBlock" (depthwise 3x3, pointwise 1x1, max-pool/channel-padded skip, activation).

TFLite pads 'SAME' asymmetrically: total = max((ceil(n/s)-1)*s + k - n, 0), before = total // 2.
For stride 1 and odd k this is symmetric (``padding=k//2``); for stride 2 it is not, so it is applied with an
explicit ``F.pad`` before an unpadded convolution.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def tf_same_pad(size: int, kernel: int, stride: int) -> tuple[int, int]:
    """(before, after) padding of TFLite 'SAME' for one spatial axis of length ``size``."""
    out = math.ceil(size / stride)
    total = max((out - 1) * stride + kernel - size, 0)
    return total // 2, total - total // 2


class SameConv2d(nn.Module):
    """A Conv2d with TFLite 'SAME' padding for a fixed square input size (padding computed once)."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, size: int, groups: int = 1) -> None:
        super().__init__()
        before, after = tf_same_pad(size, kernel, stride)
        self.symmetric = before == after
        self.pad = (before, after, before, after)
        self.conv = nn.Conv2d(
            cin, cout, kernel, stride, padding=before if self.symmetric else 0, groups=groups
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.symmetric:
            x = F.pad(x, self.pad)
        out: torch.Tensor = self.conv(x)
        return out


class BlazeBlock(nn.Module):
    """dw3x3(stride) -> pw1x1 -> + skip -> activation. The skip is max-pool 2x2/2 on stride 2 and
    is zero-padded in channels when cout > cin. ``act`` is "relu" (BlazeFace) or "prelu" (FaceMesh)."""

    def __init__(self, cin: int, cout: int, stride: int, size: int, act: str) -> None:
        super().__init__()
        if cout < cin or stride not in (1, 2):
            raise ValueError(f"unsupported block {cin}->{cout} stride {stride}")
        self.stride = stride
        self.extra_channels = cout - cin
        self.dw = SameConv2d(cin, cin, 3, stride, size, groups=cin)
        self.pw = nn.Conv2d(cin, cout, 1)
        self.act: nn.Module = nn.PReLU(cout) if act == "prelu" else nn.ReLU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.pw(self.dw(x))
        skip = F.max_pool2d(x, 2, 2) if self.stride == 2 else x
        if self.extra_channels:
            skip = F.pad(skip, (0, 0, 0, 0, 0, self.extra_channels))
        out: torch.Tensor = self.act(h + skip)
        return out
