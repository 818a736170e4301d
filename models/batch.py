"""Batched inference of the face networks: any network whose forward takes (N, 3, H, W) float32 (channels_last
memory) and returns a tuple of tensors with the batch first runs on N inputs in one call.

The per-operator cost (dispatch, oneDNN/BLAS call overhead) is paid once per call instead of once per frame,
which is what the batched face stage of recorded files (dms/batch/face_batch.py, per_frame mode) and the lockstep of
a folder's videos (dms/batch/lockstep.py, tracking mode) amortise. A sample's outputs do not depend on the other
samples in the call: the networks keep every step per sample (the native kernels loop over samples; GEMMs with
few rows per sample run one product per sample, models.layers.per_sample_gemm, and in the attention mesh's fused
sub-networks one product per stream and sample, models.streams.stream_product), so a batch of N gives exactly
the outputs of N single calls on the CPU (tests/test_face_batch.py checks it per network).
On CUDA the code path is the same; cuDNN/cuBLAS may choose other kernels per batch size, so outputs agree to
float rounding there, not bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

Net = Callable[[torch.Tensor], tuple[torch.Tensor, ...]]


def nhwc_input(x: np.ndarray, device: torch.device) -> torch.Tensor:
    """(N, H, W, C) float32 array -> (N, C, H, W) tensor on ``device``; on the CPU a view of the array (NHWC
    memory viewed as NCHW is exactly channels_last: no copy)."""
    t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
    if device.type != "cpu":
        t = t.to(device, non_blocking=True)
    return t.permute(0, 3, 1, 2)


def run_net(net: Net, x: np.ndarray, device: torch.device) -> tuple[np.ndarray, ...]:
    """``net`` on the (N, H, W, C) inputs in one call (inference mode) -> its outputs as numpy arrays, batch
    first. Raises ValueError for an input that is not a non-empty 4-D batch."""
    if x.ndim != 4 or x.shape[0] == 0:
        raise ValueError(f"expected a non-empty (N, H, W, C) batch, got shape {x.shape}")
    with torch.inference_mode():
        outputs = net(nhwc_input(x, device))
        return tuple(o.cpu().numpy() for o in outputs)
