"""The face networks' inputs made natively from the uint8 BGR frame: ``torch.ops.hmvfas.affine_crop``
(models/csrc/crops.cpp) samples the frame bilinearly through an affine map and writes float32 RGB scaled for the
network straight into the input buffer, in one pass (cv2.warpAffine + cvtColor + a float multiply before).

- ``mesh_input``: the attention mesh's crop, MediaPipe's (``roi.crop_matrix_mediapipe``, border replicated),
  times 1/255.
- ``detector_input``: the detector's letterbox, MediaPipe's (``detection.letterbox_mediapipe``: the centred square
  of side max(w, h), zero border), mapped to [-1, 1].

The cv2 functions stay the reference and the fallback (native kernels unavailable or ``face.native_kernels =
false``). Both inputs round each sample to an integer level before scaling, as the uint8 crop of cv2 (and of
MediaPipe's ImageToTensorCalculator) does: the landmarks' agreement with MediaPipe depends on it (unrounded float
samples moved them by up to 1.3 px on 500x375 images through the detector's keypoints). The letterbox is then
bit-identical to the cv2 path and the mesh crop differs by one level in ~2e-4 of its values (float summation order;
tests/test_native_crops.py). ``round_levels=False`` gives the unrounded bilinear samples. The rotated crop's
native form runs vectorised on AVX2 (kernel levels x86-64-v3 and v4); at the portable level it was measured slower
than OpenCV on a cold frame, so ``mesh_native`` says whether to use it.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from models import detection as det
from models import native
from models import roi as roi_mod
from models.errors import ModelError
from models.roi import Roi

VECTOR_LEVELS = ("x86-64-v3", "x86-64-v4")  # the kernel levels whose rotated crop is vectorised (AVX2 + FMA)


def available() -> bool:
    """The native crop operator is loaded in this process."""
    return native.is_loaded()


def mesh_native() -> bool:
    """The rotated (mesh) crop is worth running natively here: loaded, at a vectorised kernel level."""
    return native.is_loaded() and native.active_isa() in VECTOR_LEVELS


def _frame_tensor(frame_bgr: np.ndarray) -> torch.Tensor:
    """The frame as a uint8 (H, W, 3) tensor the operator reads (a view when its pixels are 3 contiguous bytes in
    rows of ascending addresses, else a contiguous copy); ModelError for anything but a non-empty uint8 BGR frame."""
    if frame_bgr.dtype != np.uint8 or frame_bgr.ndim != 3 or frame_bgr.shape[2] != 3 or 0 in frame_bgr.shape:
        raise ModelError(f"expected a non-empty (H, W, 3) uint8 BGR frame, got {frame_bgr.dtype} {frame_bgr.shape}")
    rows, pixels, channels = frame_bgr.strides
    if pixels != 3 or channels != 1 or (frame_bgr.shape[0] > 1 and rows < 3 * frame_bgr.shape[1]):
        frame_bgr = np.ascontiguousarray(frame_bgr)
    return torch.from_numpy(frame_bgr)


def affine_input(
    frame_bgr: np.ndarray,
    matrix: np.ndarray,
    out: np.ndarray,
    scale: float,
    offset: float,
    replicate: bool,
    round_levels: bool = True,
) -> np.ndarray:
    """Write ``out`` ((Ho, Wo, 3) float32, C-contiguous) = RGB bilinear samples of the frame at the 2x3 map
    ``matrix`` (output column, row, 1 -> frame x, y in pixel-index coordinates, as cv2.WARP_INVERSE_MAP), each
    rounded to an integer level when ``round_levels`` (a uint8 crop's values), times ``scale`` plus ``offset``;
    outside the frame the border is replicated or 0. Returns ``out``. ModelError for a non-finite map or a frame
    that is not (H, W, 3) uint8."""
    values = [float(v) for v in np.asarray(matrix, dtype=np.float64).reshape(6)]
    if not all(math.isfinite(v) for v in values):
        raise ModelError(f"cannot crop through a non-finite map {values}")
    if out.dtype != np.float32 or out.ndim != 3 or out.shape[2] != 3 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous (Ho, Wo, 3) float32 array, got {out.dtype} {out.shape}")
    frame = _frame_tensor(frame_bgr)
    torch.ops.hmvfas.affine_crop(frame, torch.from_numpy(out), values, scale, offset, replicate, round_levels)
    return out


def mesh_input(frame_bgr: np.ndarray, roi: Roi, out: np.ndarray) -> np.ndarray:
    """The mesh's input for ``roi`` into ``out`` ((S, S, 3) float32): MediaPipe's crop (``crop_mediapipe``: the
    map of ``crop_matrix_mediapipe``, border replicated) in RGB, times 1/255. ModelError for a non-finite ROI."""
    m = roi_mod.crop_matrix_mediapipe(roi_mod.finite_roi(roi), out.shape[0])
    return affine_input(frame_bgr, m, out, 1.0 / 255.0, 0.0, True)


def letterbox_matrix(height: int, width: int, size: int = det.INPUT_SIZE) -> tuple[np.ndarray, det.Letterbox]:
    """MediaPipe's letterbox of a height x width frame (``detection.letterbox_mediapipe``): the 2x3 map of output
    pixels to frame pixels and its ``Letterbox``."""
    side = float(max(height, width))
    k = side / size
    m = np.array([[k, 0.0, width / 2 - side / 2], [0.0, k, height / 2 - side / 2]])
    scale = size / side
    return m, det.Letterbox(scale, scale, (side - width) / 2 * scale, (side - height) / 2 * scale)


def detector_input(frame_bgr: np.ndarray, out: np.ndarray) -> det.Letterbox:
    """The detector's input into ``out`` ((S, S, 3) float32): MediaPipe's letterbox in RGB mapped to [-1, 1] (the
    zero border gives -1), as ``to_input_tensor(letterbox_mediapipe(frame), -1, 1)``; returns the letterbox."""
    if frame_bgr.ndim < 2:
        raise ModelError(f"expected a (H, W, 3) uint8 BGR frame, got shape {frame_bgr.shape}")
    m, lb = letterbox_matrix(frame_bgr.shape[0], frame_bgr.shape[1], out.shape[0])
    affine_input(frame_bgr, m, out, 2.0 / 255.0, -1.0, False)
    return lb
