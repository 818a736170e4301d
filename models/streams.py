"""Several BlazeBlock chains of the same shape (different weights) evaluated as one: "streams".

The attention mesh runs its lips and eye sub-networks on tiny maps (16x16 down to 2x2): per network, per layer,
torch's fixed cost per operator call dominates. Here S chains with identical layer shapes are laid side by side
in the channel dimension, NHWC rows (N*H*W, S*C) with stream s in channels [s*C, (s+1)*C): the per-channel steps
(3x3 depthwise, bias, PReLU, max-pool skip) run once for all streams with concatenated weights, and each 1x1
convolution is one batched matrix product over the streams (``torch.bmm`` on a (S, N*H*W, C) view). The results
equal the per-chain evaluation up to float summation order. With several samples, the layers with few rows per
sample (the 2x2 maps, the output layers) multiply per stream and sample (``stream_product``), so that a sample's
result does not depend on its batch (bit for bit on the CPU; models/batch.py).

The fused weights are non-persistent buffers rebuilt from the chains' own parameters (``refresh``), so state
dicts keep the per-chain layout.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from models.layers import BlazeBlock, FullFrameConv, Pointwise, max_pool_2x2, per_sample_gemm


def _stack_rows(rows: torch.Tensor, streams: int, width: int) -> torch.Tensor:
    """(M, S*C) -> (S, M, C) view for bmm."""
    return rows.view(-1, streams, width).transpose(0, 1)


def _unstack(out: torch.Tensor) -> torch.Tensor:
    """(S, M, C) -> (M, S*C) contiguous."""
    return out.transpose(0, 1).reshape(out.shape[1], -1)


def stream_product(rows: torch.Tensor, weights: torch.Tensor, positions: int) -> torch.Tensor:
    """The streams' 1x1 products: (N*P, S*C) rows (P = ``positions`` per sample), (S, C, O) weights ->
    (N*P, S*O). One bmm over the streams; for several samples of a layer with few rows per sample
    (``models.layers.per_sample_gemm``) one product per stream and sample instead, the matrix shapes of a batch
    of one, so that a sample's result does not depend on the batch (BLAS picks its kernel by the row count)."""
    s, c, o = weights.shape
    m = rows.shape[0]
    if m == positions or not per_sample_gemm(positions, o):
        return _unstack(torch.bmm(_stack_rows(rows, s, c), weights))
    x = rows.view(-1, positions, s, c)
    n = x.shape[0]
    outs = [torch.bmm(x[:, :, k], weights[k].expand(n, c, o)) for k in range(s)]  # (N, P, O) each
    return torch.stack(outs, 2).view(m, s * o)


class StreamBlocks(nn.Module):
    """S chains of BlazeBlocks (``chains[s][k]``, equal shapes across s) as one fused chain on (N*H*W, S*C) rows.

    ``native``: 3x3 depthwise and bias + PReLU on the native operators (models/native.py; set by the owner)."""

    def __init__(self, chains: Sequence[Sequence[BlazeBlock]]) -> None:
        super().__init__()
        self.chains = [list(c) for c in chains]  # plain lists: the parameters belong to the owning modules
        self.streams = len(self.chains)
        self.specs = [(b.cin, b.cout, b.stride, b.size) for b in self.chains[0]]
        for chain in self.chains[1:]:
            if [(b.cin, b.cout, b.stride, b.size) for b in chain] != self.specs:
                raise ValueError("stream chains must have equal block shapes")
        self.native = False
        self._names: list[tuple[str, ...]] = []
        for k in range(len(self.specs)):
            names = (f"dw_w{k}", f"dw_taps{k}", f"dw_b{k}", f"pw_w{k}", f"pw_b{k}", f"slope{k}")
            for name in names:
                self.register_buffer(name, torch.zeros(0), persistent=False)
            self._names.append(names)
        self.refresh()

    def refresh(self) -> None:
        """Rebuild the fused weights from the chains' parameters (after loading or moving them)."""
        with torch.no_grad():
            for k, names in enumerate(self._names):
                blocks = [chain[k] for chain in self.chains]
                dw = torch.cat([b.dw.conv.weight for b in blocks])  # (S*C, 1, 3, 3)
                taps = dw.reshape(dw.shape[0], 9).t().contiguous()
                dw_b = torch.cat([b.dw.conv.bias for b in blocks])  # type: ignore[misc]
                pw = torch.stack([b.pw.weight.reshape(b.cout, b.cin).t() for b in blocks]).contiguous()
                pw_b = torch.cat([b.pw.bias for b in blocks])  # type: ignore[misc]
                slope = torch.cat([cast(nn.PReLU, b.act).weight for b in blocks])
                for name, value in zip(names, (dw, taps, dw_b, pw, pw_b, slope), strict=True):
                    setattr(self, name, value.detach().clone())

    def _depthwise(self, rows: torch.Tensor, k: int, native: bool) -> torch.Tensor:
        cin, _, stride, size = self.specs[k]
        names = self._names[k]
        channels = cin * self.streams
        before = 0 if stride == 2 else 1
        out_size = size // stride
        if native:
            out: torch.Tensor = torch.ops.hmvfas.depthwise3x3(
                rows, getattr(self, names[1]), getattr(self, names[2]), size, stride, before, out_size
            )
            return out
        x = rows.view(-1, size, size, channels).permute(0, 3, 1, 2)
        pad = (0, 1, 0, 1) if stride == 2 else (1, 1, 1, 1)
        y = F.conv2d(F.pad(x, pad), getattr(self, names[0]), getattr(self, names[2]), stride, 0, 1, channels)
        return y.permute(0, 2, 3, 1).reshape(-1, channels)

    def block(self, rows: torch.Tensor, k: int) -> torch.Tensor:
        """Block k of every stream: (N*size*size, S*cin) -> (N*out*out, S*cout)."""
        cin, cout, stride, size = self.specs[k]
        names = self._names[k]
        s = self.streams
        native = self.native and rows.device.type == "cpu"
        h = self._depthwise(rows, k, native)
        out = stream_product(h, getattr(self, names[3]), (size // stride) ** 2)  # (M', S*cout)
        if stride == 2:
            skip = max_pool_2x2(rows.view(-1, size, size, s * cin).permute(0, 3, 1, 2))
            skip = skip.permute(0, 2, 3, 1).reshape(-1, s * cin)
        else:
            skip = rows
        if cout == cin:
            out += skip
        else:
            out.view(-1, s, cout)[:, :, :cin] += skip.view(-1, s, cin)
        if native:
            result: torch.Tensor = torch.ops.hmvfas.bias_prelu_(out, getattr(self, names[4]), getattr(self, names[5]))
            return result
        return F.prelu(out + getattr(self, names[4]), getattr(self, names[5]))

    def forward(self, rows: torch.Tensor) -> torch.Tensor:
        for k in range(len(self.specs)):
            rows = self.block(rows, k)
        return rows


class StreamHeads(nn.Module):
    """S point heads (1x1 reduce + PReLU, one 32-channel block, a VALID convolution over the whole final map) as
    one fused step on (N*P, S*C) rows; ``outs[s]`` outputs per stream, returned as a list of (N, outs[s])."""

    def __init__(
        self,
        reduces: Sequence[tuple[Pointwise, nn.PReLU]],
        narrows: Sequence[BlazeBlock],
        finals: Sequence[FullFrameConv],
    ) -> None:
        super().__init__()
        self.reduces = list(reduces)
        self.finals = list(finals)
        self.streams = len(self.reduces)
        self.narrow = StreamBlocks([[b] for b in narrows])
        self.outs = [f.out_channels for f in self.finals]
        self.width = self.reduces[0][0].in_channels
        self.positions = self.finals[0].kernel_size[0] * self.finals[0].kernel_size[1]
        self.native = False
        for name in ("red_w", "red_b", "red_slope", "fin_w", "fin_b"):
            self.register_buffer(name, torch.zeros(0), persistent=False)
        self.red_w: torch.Tensor
        self.red_b: torch.Tensor
        self.red_slope: torch.Tensor
        self.fin_w: torch.Tensor
        self.fin_b: torch.Tensor
        self.refresh()

    def refresh(self) -> None:
        with torch.no_grad():
            self.narrow.refresh()
            self.red_w = torch.stack([p.weight.reshape(p.out_channels, p.in_channels).t() for p, _ in self.reduces])
            self.red_b = torch.cat([p.bias for p, _ in self.reduces]).detach().clone()  # type: ignore[misc]
            self.red_slope = torch.cat([a.weight for _, a in self.reduces]).detach().clone()
            widest = max(self.outs)
            fin_w = torch.zeros(self.streams, self.positions * 32, widest)
            fin_b = torch.zeros(self.streams, 1, widest)
            for s, f in enumerate(self.finals):
                w = f.weight.permute(0, 2, 3, 1).reshape(f.out_channels, -1)  # H, W, C order per sample
                fin_w[s, :, : f.out_channels] = w.t()
                assert f.bias is not None
                fin_b[s, 0, : f.out_channels] = f.bias
            self.fin_w = fin_w.to(self.red_w.device)
            self.fin_b = fin_b.to(self.red_w.device)
            self.red_w = self.red_w.detach().contiguous()

    def forward(self, rows: torch.Tensor) -> list[torch.Tensor]:
        s = self.streams
        native = self.native and rows.device.type == "cpu"
        self.narrow.native = native
        reduced = stream_product(rows, self.red_w, self.positions)
        if native:
            reduced = torch.ops.hmvfas.bias_prelu_(reduced, self.red_b, self.red_slope)
        else:
            reduced = F.prelu(reduced + self.red_b, self.red_slope)
        narrow = self.narrow(reduced)  # (N*P, S*32)
        flat = narrow.view(-1, self.positions, s, 32).permute(2, 0, 1, 3).reshape(s, -1, self.positions * 32)
        if flat.shape[1] == 1:
            out = torch.baddbmm(self.fin_b, flat, self.fin_w)  # (S, 1, widest)
            return [out[k, :, : self.outs[k]] for k in range(s)]
        # several samples: one product per stream and sample (one row each; see ``stream_product``)
        n, widest = flat.shape[1], self.fin_w.shape[2]
        outs = []
        for k in range(s):
            one = torch.baddbmm(
                self.fin_b[k].expand(n, 1, widest),
                flat[k].unsqueeze(1),
                self.fin_w[k].expand(n, -1, -1),
            )
            outs.append(one[:, 0, : self.outs[k]])
        return outs
