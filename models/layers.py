"""Building blocks shared by the BlazeFace and FaceMesh ports, written for fast CPU inference on channels_last
tensors while keeping plain ``nn.Conv2d`` parameter names (so the converted state dicts load unchanged).

- TFLite pads 'SAME' asymmetrically: total = max((ceil(n/s)-1)*s + k - n, 0), before = total // 2. For
  stride 1 and odd k this is symmetric; for the stride-2 layers here it is (before, before + 1). Instead of
  an ``F.pad`` copy, the k x k kernel is embedded in a (k+1) x (k+1) kernel whose first row and column are
  zero, and the input is padded symmetrically by ``before + 1``: the same sums, one oneDNN convolution.
- 1x1 convolutions (and FaceMesh's 3x3-on-3x3 output layers) run as one matrix product on the NHWC memory of a
  channels_last tensor (a view, no copy); torch would otherwise pick its slow THNN path for 1x1
  convolutions on one thread.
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


def nhwc_rows(x: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) -> (N*H*W, C); a view when ``x`` is channels_last-contiguous."""
    return x.permute(0, 2, 3, 1).reshape(-1, x.shape[1])


def rows_to_nchw(rows: torch.Tensor, n: int, h: int, w: int) -> torch.Tensor:
    """(N*H*W, C) -> (N, C, H, W) channels_last view."""
    return rows.view(n, h, w, rows.shape[1]).permute(0, 3, 1, 2)


DENSE_MAX_OUTPUTS = 9  # depthwise layers with at most this many output positions use the dense form


def max_pool_2x2(x: torch.Tensor) -> torch.Tensor:
    """2x2/2 max-pool (even H, W). On large maps the maximum of four strided views beats max_pool2d (which
    also computes indices) by ~3x on CPU; on small maps max_pool2d is faster."""
    if x.shape[-1] >= 48:
        top = torch.maximum(x[:, :, 0::2, 0::2], x[:, :, 0::2, 1::2])
        return torch.maximum(top, torch.maximum(x[:, :, 1::2, 0::2], x[:, :, 1::2, 1::2]))
    return F.max_pool2d(x, 2, 2)


class SameConv2d(nn.Module):
    """A Conv2d with TFLite 'SAME' padding for a fixed square input size.

    A depthwise convolution whose output has at most ``DENSE_MAX_OUTPUTS`` positions (FaceMesh's 3x3 heads) is
    also available as a dense per-channel operator (output position x input position x channel) applied to
    NHWC rows with one multiply and one sum: on such tiny maps a oneDNN call costs ~35 us of fixed overhead,
    the dense form ~5-10 us."""

    def __init__(self, cin: int, cout: int, kernel: int, stride: int, size: int, groups: int = 1) -> None:
        super().__init__()
        before, after = tf_same_pad(size, kernel, stride)
        if after not in (before, before + 1):
            raise ValueError(f"unsupported SAME padding {before}, {after}")
        self.grow = after != before
        self.padding = after
        self.stride = stride
        self.groups = groups
        self.conv = nn.Conv2d(cin, cout, kernel, stride, padding=0, groups=groups)
        self.size = size
        self.tf_pad = (before, after, before, after)
        self.out_size = math.ceil(size / stride)
        self.dense = groups == cin == cout and self.out_size**2 <= DENSE_MAX_OUTPUTS
        self.kernel: torch.Tensor
        self.register_buffer("kernel", self._grown_kernel(), persistent=False)
        self.operator: torch.Tensor
        self.register_buffer("operator", self._dense_operator(), persistent=False)
        self.register_load_state_dict_post_hook(  # type: ignore[no-untyped-call]
            lambda module, _keys: module.refresh()
        )

    def _grown_kernel(self) -> torch.Tensor:
        with torch.no_grad():
            w = self.conv.weight.detach()
            return F.pad(w, (1, 0, 1, 0)) if self.grow else w.clone()

    def _dense_operator(self) -> torch.Tensor:
        """(out positions, in positions, C): the response of the bias-free convolution to each unit input."""
        if not self.dense:
            return torch.zeros(0)
        q, c = self.size * self.size, self.conv.in_channels
        with torch.no_grad():
            w = self.conv.weight.detach()
            basis = torch.eye(q, device=w.device).reshape(q, 1, self.size, self.size).expand(q, c, -1, -1)
            resp = F.conv2d(F.pad(basis, self.tf_pad), w, None, self.stride, 0, 1, self.groups)
            return resp.reshape(q, c, self.out_size**2).permute(2, 0, 1).contiguous()

    def refresh(self) -> None:
        """Rebuild the padded kernel and dense operator from ``conv.weight`` (run after load_state_dict)."""
        device = self.kernel.device
        self.kernel = self._grown_kernel().to(device).contiguous(memory_format=torch.channels_last)
        self.operator = self._dense_operator().to(device)

    def dense_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Depthwise convolution of (N*H*W, C) NHWC rows with the dense operator -> (N*Ho*Wo, C) rows."""
        c = self.conv.in_channels
        out = (self.operator * rows.view(-1, 1, self.size * self.size, c)).sum(2)
        if self.conv.bias is not None:
            out += self.conv.bias
        return out.reshape(-1, c)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(x, self.kernel, self.conv.bias, self.stride, self.padding, 1, self.groups)


class Pointwise(nn.Conv2d):
    """1x1 convolution evaluated as ``rows @ W^T + bias`` on (N*H*W, C) rows."""

    def __init__(self, cin: int, cout: int) -> None:
        super().__init__(cin, cout, 1)

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        assert self.bias is not None
        # mm + in-place bias: a frozen graph would split addmm into mm + an out-of-place add
        out = torch.mm(rows, self.weight.reshape(self.out_channels, self.in_channels).t())
        return out.add_(self.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        return rows_to_nchw(self.rows(nhwc_rows(x)), n, h, w)


class FullFrameConv(nn.Conv2d):
    """A k x k VALID convolution on a k x k map (1 x 1 output) as one matrix product: (N, k*k*C) -> (N, O)."""

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        """(N*k*k, C) NHWC rows -> (N, O)."""
        assert self.bias is not None
        k = self.kernel_size[0] * self.kernel_size[1]
        flat = rows.reshape(-1, k * self.in_channels)  # H, W, C order per sample
        weight = self.weight.permute(0, 2, 3, 1).reshape(self.out_channels, -1)
        return torch.mm(flat, weight.t()).add_(self.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.rows(nhwc_rows(x))


class BlazeBlock(nn.Module):
    """dw3x3(stride) -> pw1x1 -> + skip -> activation. The skip is max-pool 2x2/2 on stride 2 and is
    zero-padded in channels when cout > cin (added to the first cin channels). ``act``: "relu" or "prelu".

    ``rows`` works on (N*H*W, C) NHWC rows with the sizes fixed at construction (no shape reads, so a traced
    graph has no size ops); ``forward`` wraps it for (N, C, H, W) tensors."""

    def __init__(self, cin: int, cout: int, stride: int, size: int, act: str) -> None:
        super().__init__()
        if cout < cin or stride not in (1, 2) or size % stride:
            raise ValueError(f"unsupported block {cin}->{cout} stride {stride} size {size}")
        self.stride = stride
        self.cin = cin
        self.cout = cout
        self.size = size
        self.out_size = size // stride
        self.dw = SameConv2d(cin, cin, 3, stride, size, groups=cin)
        self.pw = Pointwise(cin, cout)
        self.act: nn.Module = nn.PReLU(cout) if act == "prelu" else nn.ReLU(inplace=True)

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        x = rows.view(-1, self.size, self.size, self.cin).permute(0, 3, 1, 2)  # channels_last view
        if self.dw.dense:
            out = self.pw.rows(self.dw.dense_rows(rows))
        else:
            out = self.pw.rows(self.dw(x).permute(0, 2, 3, 1).reshape(-1, self.cin))
        skip = max_pool_2x2(x).permute(0, 2, 3, 1).reshape(-1, self.cin) if self.stride == 2 else rows
        if self.cout > self.cin:
            out[:, : self.cin] += skip
        else:
            out += skip
        act: torch.Tensor = self.act(out)
        return act

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return rows_to_nchw(self.rows(nhwc_rows(x)), x.shape[0], self.out_size, self.out_size)
