"""Building blocks shared by the BlazeFace and FaceMesh ports, written for fast CPU inference on channels_last
tensors while keeping plain ``nn.Conv2d`` parameter names (so the converted state dicts load unchanged).

- TFLite pads 'SAME' asymmetrically: total = max((ceil(n/s)-1)*s + k - n, 0), before = total // 2. For
  stride 1 and odd k this is symmetric; for the stride-2 layers here it is (before, before + 1). Instead of
  an ``F.pad`` copy, the k x k kernel is embedded in a (k+1) x (k+1) kernel whose first row and column are
  zero, and the input is padded symmetrically by ``before + 1``: the same sums, one oneDNN convolution.
- 1x1 convolutions (and FaceMesh's 3x3-on-3x3 output layers) run as one matrix product on the NHWC memory of a
  channels_last tensor (a view, no copy); torch would otherwise pick its slow THNN path for 1x1
  convolutions on one thread.
- With the native kernels (models/native.py) the blocks skip torch's per-operator cost where it dominated:
  each BlazeBlock is one fused native operator (3x3 depthwise, GEMM, skip, bias + activation in one dispatch);
  residual 1x1 products are added into the skip in place (one GEMM with beta = 1) wherever the block owns the
  skip, on both paths.
- Batch invariance: a sample's outputs never depend on the other samples of its batch (see
  ``per_sample_gemm``), so batched and frame-by-frame inference agree bit for bit on the CPU.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol, cast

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
GATHER_MAX_ELEMENTS = 100_000  # larger depthwise layers with at most this many gathered tap values use taps


def max_pool_2x2(x: torch.Tensor) -> torch.Tensor:
    """2x2/2 max-pool (even H, W). On large maps the maximum of four strided views beats max_pool2d (which
    also computes indices) by ~3x on CPU; on small maps max_pool2d is faster."""
    if x.shape[-1] >= 48:
        top = torch.maximum(x[:, :, 0::2, 0::2], x[:, :, 0::2, 1::2])
        return torch.maximum(top, torch.maximum(x[:, :, 1::2, 0::2], x[:, :, 1::2, 1::2]))
    return F.max_pool2d(x, 2, 2)


def dense_depthwise_rows(rows: torch.Tensor, operator: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """Depthwise convolution of (N*Q, C) NHWC rows with a dense (P, Q, C) per-channel operator (output
    position x input position x channel; see ``SameConv2d``) -> (N*P, C) rows."""
    c = operator.shape[2]
    out = (operator * rows.view(-1, 1, operator.shape[1], c)).sum(2)
    if bias is not None:
        out += bias
    return out.reshape(-1, c)


def gathered_depthwise_rows(
    rows: torch.Tensor, taps: torch.Tensor, tap_weight: torch.Tensor, bias: torch.Tensor | None, positions: int
) -> torch.Tensor:
    """Depthwise convolution of (N*Q, C) NHWC rows (Q = ``positions`` per sample) as gathered taps: ``taps``
    (P*T,) holds the input position of each of the T taps of every output position (Q = padding, a zero row
    appended here), ``tap_weight`` (T, C) the weights -> (N*P, C) rows."""
    c, count = tap_weight.shape[1], tap_weight.shape[0]
    padded = F.pad(rows.view(-1, positions, c), (0, 0, 0, 1))
    windows = padded.index_select(1, taps).view(-1, taps.shape[0] // count, count, c)
    out = (windows * tap_weight).sum(2)
    if bias is not None:
        out += bias
    return out.reshape(-1, c)


class SameConv2d(nn.Module):
    """A Conv2d with TFLite 'SAME' padding for a fixed square input size.

    A depthwise convolution whose output has at most ``DENSE_MAX_OUTPUTS`` positions (FaceMesh's 3x3 heads) is
    also available as a dense per-channel operator (output position x input position x channel) applied to
    NHWC rows with one multiply and one sum: on such tiny maps a oneDNN call costs ~35 us of fixed overhead,
    the dense form ~5-10 us.

    A depthwise layer with a few more output positions runs as gathered taps on NHWC rows: one
    ``index_select`` of the k*k input rows of every output position (padding points at an appended zero row),
    a multiply by the (k*k, C) weights and a sum over the taps. It is chosen when the gathered windows hold at
    most ``gather_max_elements`` values (output positions x k*k x C; default ``GATHER_MAX_ELEMENTS``, 0 = off):
    a oneDNN call costs ~40-60 us of fixed overhead on one core, the gathered taps ~35-50 us at that size and
    ~17 us on a 4x4 map (measured per layer on the shared 2-core box: 6x6x128 34 vs 61 us, 8x8x96 40 vs 65,
    12x12 out of 24x24x64 strided 42 vs 66; past ~100k values, e.g. 12x12x128 at stride 1, 167 vs 67).

    ``native`` (set by models.native.enable on CPU float32 models): every 3x3 depthwise layer instead runs the
    native operator ``torch.ops.hmvfas.depthwise3x3`` (models/csrc/face_ops.cpp), ~4-30 us per layer; the forms
    above remain the path without it (and on CUDA)."""

    def __init__(
        self,
        cin: int,
        cout: int,
        kernel: int,
        stride: int,
        size: int,
        groups: int = 1,
        gather_max_elements: int | None = None,
    ) -> None:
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
        depthwise = groups == cin == cout
        self.depthwise = depthwise
        self.native = False  # the native operator (models.native.enable switches capable layers on)
        self.dense = depthwise and self.out_size**2 <= DENSE_MAX_OUTPUTS
        limit = GATHER_MAX_ELEMENTS if gather_max_elements is None else gather_max_elements
        self.gather = depthwise and not self.dense and self.out_size**2 * kernel * kernel * cin <= limit
        self.taps: torch.Tensor
        self.register_buffer("taps", self._tap_indices(), persistent=False)
        self.tap_weight: torch.Tensor
        self.register_buffer("tap_weight", self._tap_weight(), persistent=False)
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

    def _tap_indices(self) -> torch.Tensor:
        """(out positions * k*k,) input position of every tap (row-major over output, then kernel); taps in
        the 'SAME' padding point at position size*size (the zero row appended by ``gather_rows``)."""
        if not self.gather:
            return torch.zeros(0, dtype=torch.long)
        k, s, n = self.conv.kernel_size[0], self.stride, self.size
        before = self.tf_pad[0]
        idx = []
        for oi in range(self.out_size):
            for oj in range(self.out_size):
                for ki in range(k):
                    for kj in range(k):
                        i, j = oi * s - before + ki, oj * s - before + kj
                        idx.append(i * n + j if 0 <= i < n and 0 <= j < n else n * n)
        return torch.tensor(idx, dtype=torch.long)

    def _tap_weight(self) -> torch.Tensor:
        """(k*k, C) depthwise weights, tap-major (the order of ``_tap_indices``; also the native operator's)."""
        if not self.depthwise:
            return torch.zeros(0)
        with torch.no_grad():
            return self.conv.weight.detach().reshape(self.conv.in_channels, -1).t().contiguous()

    def refresh(self) -> None:
        """Rebuild the padded kernel, dense operator and tap weights from ``conv.weight`` (run after
        load_state_dict)."""
        device = self.kernel.device
        self.kernel = self._grown_kernel().to(device).contiguous(memory_format=torch.channels_last)
        self.operator = self._dense_operator().to(device)
        self.taps = self._tap_indices().to(device)
        self.tap_weight = self._tap_weight().to(device)

    def gather_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Depthwise convolution of (N*H*W, C) NHWC rows as gathered taps -> (N*Ho*Wo, C) rows."""
        return gathered_depthwise_rows(rows, self.taps, self.tap_weight, self.conv.bias, self.size * self.size)

    def native_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Depthwise 3x3 convolution of contiguous (N*H*W, C) float32 CPU rows with the native operator
        ``torch.ops.hmvfas.depthwise3x3`` (models/native.py; must be loaded) -> (N*Ho*Wo, C) rows."""
        assert self.conv.bias is not None
        out: torch.Tensor = torch.ops.hmvfas.depthwise3x3(
            rows.contiguous(), self.tap_weight, self.conv.bias, self.size, self.stride, self.tf_pad[0], self.out_size
        )
        return out

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        """The convolution on (N*H*W, C) NHWC rows -> (N*Ho*Wo, Cout) rows, by the fastest available form."""
        if self.native and rows.device.type == "cpu":
            return self.native_rows(rows)
        if self.dense:
            return self.dense_rows(rows)
        if self.gather:
            return self.gather_rows(rows)
        x = rows.view(-1, self.size, self.size, self.conv.in_channels).permute(0, 3, 1, 2)  # channels_last view
        return nhwc_rows(self(x))

    def dense_rows(self, rows: torch.Tensor) -> torch.Tensor:
        """Depthwise convolution of (N*H*W, C) NHWC rows with the dense operator -> (N*Ho*Wo, C) rows."""
        return dense_depthwise_rows(rows, self.operator, self.conv.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.conv2d(x, self.kernel, self.conv.bias, self.stride, self.padding, 1, self.groups)

    def forward_unbiased(self, x: torch.Tensor) -> torch.Tensor:
        """The convolution without its bias, as an explicit TFLite 'SAME' ``F.pad`` and the k x k VALID
        convolution (on the CPU the pad copy of a 3-channel input costs less than the grown kernel's extra
        taps); for a fused native bias + activation afterwards."""
        return F.conv2d(F.pad(x, self.tf_pad), self.conv.weight, None, self.stride, 0, 1, self.groups)


# GEMMs whose per-sample row count is below this, or whose output is narrower than PER_SAMPLE_MAX_OUT, run as
# one batched matrix product per sample (bmm over the batch): BLAS picks its kernel by the total row count, and
# for few rows (or 1-2 output columns) a row's sums then depend on how many samples share the call (measured
# with torch 2.13's CPU BLAS: 1-15 rows, or M mod 4 for one output column). A bmm computes every sample with the
# same kernel whatever the batch size, so a sample's result is the same in a batch of 1 or of 32.
PER_SAMPLE_MIN_ROWS = 16
PER_SAMPLE_MAX_OUT = 8


def per_sample_gemm(positions: int | None, cout: int) -> bool:
    """Whether a GEMM with ``positions`` rows per sample and ``cout`` outputs runs per sample (see above)."""
    return positions is not None and (positions < PER_SAMPLE_MIN_ROWS or cout < PER_SAMPLE_MAX_OUT)


def sample_product(rows: torch.Tensor, weight_t: torch.Tensor, positions: int) -> torch.Tensor:
    """``rows @ weight_t`` for (N*positions, K) rows as one matrix product per sample -> (N*positions, O)."""
    x = rows.reshape(-1, positions, weight_t.shape[0])
    return torch.bmm(x, weight_t.expand(x.shape[0], -1, -1)).view(-1, weight_t.shape[1])


def sample_accumulate(acc: torch.Tensor, rows: torch.Tensor, weight_t: torch.Tensor, positions: int) -> torch.Tensor:
    """``acc += rows @ weight_t`` in place, one matrix product per sample (``acc`` contiguous (N*positions, O))."""
    x = rows.reshape(-1, positions, weight_t.shape[0])
    acc.view(-1, positions, weight_t.shape[1]).baddbmm_(x, weight_t.expand(x.shape[0], -1, -1))
    return acc


class Pointwise(nn.Conv2d):
    """1x1 convolution evaluated as ``rows @ W^T + bias`` on (N*H*W, C) rows.

    ``positions`` (H*W per sample, when the caller knows it): a layer with few rows per sample or few outputs
    then multiplies per sample (``per_sample_gemm``), so that batching never changes a sample's result."""

    def __init__(self, cin: int, cout: int, positions: int | None = None) -> None:
        super().__init__(cin, cout, 1)
        self.positions = positions
        self.per_sample = per_sample_gemm(positions, cout)

    def weight_t(self) -> torch.Tensor:
        """(Cin, Cout) view of the weight."""
        return self.weight.reshape(self.out_channels, self.in_channels).t()

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        assert self.bias is not None
        # product + in-place bias: a fused addmm would be split into mm + an out-of-place add by some runtimes
        return self.product(rows).add_(self.bias)

    def accumulate_rows(self, acc: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``acc += rows @ W^T + bias`` in place (one GEMM with beta = 1, no separate add of ``acc``)."""
        assert self.bias is not None
        return self.accumulate_product(acc, rows).add_(self.bias)

    def product(self, rows: torch.Tensor) -> torch.Tensor:
        """``rows @ W^T`` without the bias (for a fused bias + activation afterwards)."""
        if self.per_sample and self.positions is not None:
            return sample_product(rows, self.weight_t(), self.positions)
        return torch.mm(rows, self.weight_t())

    def accumulate_product(self, acc: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``acc += rows @ W^T`` in place, without the bias."""
        if self.per_sample and self.positions is not None:
            return sample_accumulate(acc, rows, self.weight_t(), self.positions)
        return acc.addmm_(rows, self.weight_t())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        n, _, h, w = x.shape
        return rows_to_nchw(self.rows(nhwc_rows(x)), n, h, w)


def stem_rows(stem: SameConv2d, act: nn.Module, x: torch.Tensor, native: bool) -> torch.Tensor:
    """act(stem(x)) as (N*Ho*Wo, C) NHWC rows; ``native`` (CPU only): unbiased convolution, then the native
    bias + activation in place."""
    if native and x.device.type == "cpu":
        return bias_act_native(nhwc_rows(stem.forward_unbiased(x)).contiguous(), stem.conv.bias, act)
    out: torch.Tensor = act(nhwc_rows(stem(x)))
    return out


class RowLayer(Protocol):
    """A layer on NHWC rows: ``rows`` = product + bias, ``product`` without it (``Pointwise``, the iris net's
    2x2/2 convolution)."""

    bias: torch.Tensor | None

    def rows(self, x: torch.Tensor) -> torch.Tensor: ...

    def product(self, x: torch.Tensor) -> torch.Tensor: ...


def linear_act(layer: RowLayer, x: torch.Tensor, act: nn.Module, native: bool) -> torch.Tensor:
    """act(layer(x)); ``native``: the product, then the native bias + activation in place."""
    if native:
        return bias_act_native(layer.product(x), layer.bias, act)
    out: torch.Tensor = act(layer.rows(x))
    return out


def residual_act(
    pw: Pointwise,
    h: torch.Tensor,
    skip: torch.Tensor,
    skip_channels: int,
    act: nn.Module,
    accumulate: bool,
    native: bool,
) -> torch.Tensor:
    """act(pw(h) + skip), the (rows, ``skip_channels``) skip zero-padded in channels when pw's output is wider.
    ``accumulate`` (equal widths and the caller owns ``skip``): the product is added into ``skip`` in place;
    ``native``: the bias + activation run as one native in-place pass."""
    if accumulate:
        out = pw.accumulate_product(skip, h) if native else pw.accumulate_rows(skip, h)
    else:
        out = pw.product(h) if native else pw.rows(h)
        if pw.out_channels > skip_channels:
            out[:, :skip_channels] += skip
        else:
            out += skip
    if native:
        return bias_act_native(out, pw.bias, act)
    activated: torch.Tensor = act(out)
    return activated


_EMPTY = torch.zeros(0)


def native_slope(act: nn.Module) -> torch.Tensor:
    """The slopes a fused native block takes for ``act``: an nn.PReLU's weight, an empty tensor for ReLU."""
    return act.weight if isinstance(act, nn.PReLU) else _EMPTY


def native_positions(positions: int | None, per_sample: bool) -> int:
    """A fused native block's ``positions`` argument: rows per sample of a per-sample GEMM, 0 for one GEMM."""
    return positions if per_sample and positions is not None else 0


class NativeArgsCache(Protocol):
    _native_args: tuple[object, ...] | None


def drop_native_args_on_load(module: nn.Module) -> None:
    """A block caches the tensors its fused native operator takes (gathering them through nn.Module attribute
    lookups costs ~10 us per block call); loading a state dict replaces derived buffers, so it drops the cache
    (it is rebuilt on the next call). Blocks also drop it in ``_apply`` (device or dtype moves)."""

    def drop(mod: nn.Module, _keys: object) -> None:
        cast(NativeArgsCache, mod)._native_args = None

    module.register_load_state_dict_post_hook(drop)  # type: ignore[no-untyped-call]


def bias_act_native(x: torch.Tensor, bias: torch.Tensor | None, act: nn.Module) -> torch.Tensor:
    """act(x + bias) for (M, C) contiguous CPU rows with the native in-place operator
    ``torch.ops.hmvfas.bias_prelu_`` (models/native.py; must be loaded); ``act`` is an nn.PReLU or nn.ReLU."""
    assert bias is not None
    slope = act.weight if isinstance(act, nn.PReLU) else torch.zeros_like(bias)
    out: torch.Tensor = torch.ops.hmvfas.bias_prelu_(x, bias, slope)
    return out


class FullFrameConv(nn.Conv2d):
    """A k x k VALID convolution on a k x k map (1 x 1 output) as one matrix product per sample (one row each:
    see ``per_sample_gemm``): (N*k*k, C) NHWC rows -> (N, O)."""

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        """(N*k*k, C) NHWC rows -> (N, O)."""
        assert self.bias is not None
        k = self.kernel_size[0] * self.kernel_size[1]
        flat = rows.reshape(-1, k * self.in_channels)  # H, W, C order per sample
        weight = self.weight.permute(0, 2, 3, 1).reshape(self.out_channels, -1)
        return sample_product(flat, weight.t(), 1).add_(self.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.rows(nhwc_rows(x))


class BlazeBlock(nn.Module):
    """dw3x3(stride) -> pw1x1 -> + skip -> activation. The skip is max-pool 2x2/2 on stride 2 and is
    zero-padded in channels when cout > cin (added to the first cin channels). ``act``: "relu" or "prelu".

    ``rows`` works on (N*H*W, C) NHWC rows with the sizes fixed at construction; ``forward`` wraps it for
    (N, C, H, W) tensors. With ``native`` (and a native depthwise layer) ``rows`` is one call of the fused
    operator ``torch.ops.hmvfas.blaze_block``, which does the same steps in the same order.

    With cin == cout the 1x1 convolution is added into the skip in place (one GEMM with beta = 1 and the
    bias, instead of a GEMM and two adds): always on stride 2, where the skip is a fresh max-pool; on stride 1
    the skip is the input rows, so only with ``consume_input`` (the block may overwrite its input; for blocks
    whose input nobody reads afterwards, set by the network; default off)."""

    def __init__(self, cin: int, cout: int, stride: int, size: int, act: str, consume_input: bool = False) -> None:
        super().__init__()
        if cout < cin or stride not in (1, 2) or size % stride:
            raise ValueError(f"unsupported block {cin}->{cout} stride {stride} size {size}")
        self.stride = stride
        self.cin = cin
        self.cout = cout
        self.size = size
        self.out_size = size // stride
        self.dw = SameConv2d(cin, cin, 3, stride, size, groups=cin)
        self.pw = Pointwise(cin, cout, self.out_size**2)
        self.act: nn.Module = nn.PReLU(cout) if act == "prelu" else nn.ReLU(inplace=True)
        self.accumulate = cin == cout and (stride == 2 or consume_input)
        self.native = False  # the fused native block (models.native.enable switches it on for CPU)
        self._native_args: tuple[object, ...] | None = None
        drop_native_args_on_load(self)

    def rows(self, rows: torch.Tensor) -> torch.Tensor:
        if self.native and self.dw.native and rows.device.type == "cpu":
            args = self._native_args
            if args is None:
                args = self._native_args = (
                    self.dw.tap_weight,
                    self.dw.conv.bias,
                    self.pw.weight,
                    self.pw.bias,
                    native_slope(self.act),
                    self.size,
                    self.stride,
                    self.dw.tf_pad[0],
                    native_positions(self.pw.positions, self.pw.per_sample),
                    self.accumulate,
                )
            out: torch.Tensor = torch.ops.hmvfas.blaze_block(rows, *args)
            return out
        x = rows.view(-1, self.size, self.size, self.cin).permute(0, 3, 1, 2)  # channels_last view
        h = self.dw.rows(rows)
        skip = max_pool_2x2(x).permute(0, 2, 3, 1).reshape(-1, self.cin) if self.stride == 2 else rows
        native = self.native and rows.device.type == "cpu"
        return residual_act(self.pw, h, skip, self.cin, self.act, self.accumulate, native)

    def _apply(self, fn: Callable[[torch.Tensor], torch.Tensor], recurse: bool = True) -> BlazeBlock:
        self._native_args = None  # moved or cast: the cached tensors are stale
        return super()._apply(fn, recurse)  # type: ignore[no-untyped-call,no-any-return]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C, H, W) -> (N, Cout, H/stride, W/stride); never overwrites ``x`` (its rows are copied when the
        block would add into them)."""
        rows = nhwc_rows(x)
        if self.accumulate and self.stride == 1:
            rows = rows.clone()
        return rows_to_nchw(self.rows(rows), x.shape[0], self.out_size, self.out_size)
