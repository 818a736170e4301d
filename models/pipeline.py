"""Face detection and landmarks on one frame: OpenCV/numpy pre/post-processing around an inference backend.

The backend runs the two networks on NHWC float32 arrays. ``TorchBackend`` is the run-time one (the torch
ports with the converted weights); tests plug in a TFLite interpreter with the same interface (the reference).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
from torch import nn

from models import detection as det
from models import native
from models import roi as roi_mod
from models.detection import Detection
from models.device import select_device
from models.loading import WEIGHTS_DIR, load_model
from models.native import NativeStatus
from models.roi import Roi


class InferenceBackend(Protocol):
    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(1, 128, 128, 3) float32 in [-1, 1] -> regressors (896, 16), logits (896,)."""
        ...

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """(1, 192, 192, 3) float32 in [0, 1] -> landmarks (468, 3) in crop px, presence logit."""
        ...


def freeze(model: nn.Module, example: torch.Tensor) -> nn.Module:
    """``torch.jit.trace`` + ``freeze`` of an inference model (weights folded as constants, no Python per op:
    ~25 % faster on CPU). torch marks TorchScript deprecated, so its warnings are silenced and any failure
    falls back to the eager module."""
    try:
        with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
            warnings.simplefilter("ignore")
            frozen = torch.jit.freeze(torch.jit.trace(model, example))  # type: ignore[no-untyped-call]
            frozen(example)
    except Exception:  # TorchScript missing or unable to trace: eager is correct, only slower
        return model
    return frozen  # type: ignore[no-any-return]


def enable_native(wanted: bool, *models: nn.Module) -> NativeStatus:
    """``models.native.enable`` on each CPU model when ``wanted``; the status of the last (all share one
    library), or why nothing was switched."""
    if not wanted:
        return NativeStatus(False, "disabled by configuration")
    status = NativeStatus(False, "no CPU model")
    for model in models:
        if next(model.parameters()).device.type == "cpu":
            status = native.enable(model)
    return status


class TorchBackend:
    """BlazeFace short range and FaceMesh as torch modules (channels_last, inference mode) on one device.

    ``jit`` (default True) runs traced-and-frozen TorchScript versions of the modules (see ``freeze``).
    ``native`` (default True): on the CPU, the depthwise layers and the bias + activation steps use the native
    operators (models/native.py), built on first use; without a compiler they stay on torch's operators (one
    line on stderr says so). ``native_status`` tells which."""

    def __init__(
        self,
        device: str | torch.device = "auto",
        weights_dir: Path = WEIGHTS_DIR,
        jit: bool = True,
        native: bool = True,
    ) -> None:
        self.device = device if isinstance(device, torch.device) else select_device(device)
        self.blazeface = load_model("blazeface_short", self.device, weights_dir)
        self.facemesh = load_model("facemesh", self.device, weights_dir)
        self.native_status = enable_native(native, self.blazeface, self.facemesh)
        if jit:
            cl = torch.channels_last
            self.blazeface = freeze(
                self.blazeface, torch.zeros(1, 3, 128, 128, device=self.device).to(memory_format=cl)
            )
            self.facemesh = freeze(self.facemesh, torch.zeros(1, 3, 192, 192, device=self.device).to(memory_format=cl))

    def _tensor(self, x: np.ndarray) -> torch.Tensor:
        # NHWC memory viewed as NCHW is exactly channels_last: no copy on CPU
        t = torch.from_numpy(x)
        if self.device.type != "cpu":
            t = t.to(self.device, non_blocking=True)
        return t.permute(0, 3, 1, 2)

    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            reg, logit = self.blazeface(self._tensor(x))
            return reg[0].cpu().numpy(), logit[0, :, 0].cpu().numpy()

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        with torch.inference_mode():
            lm, flag = self.facemesh(self._tensor(x))
            return lm[0].cpu().numpy().reshape(-1, 3), float(flag.reshape(-1)[0].item())


@dataclass(frozen=True)
class MeshResult:
    landmarks: np.ndarray  # (468, 3) float64 frame px (z scaled like x); (478, 3) from the attention mesh
    presence: float  # face-presence probability in [0, 1]
    roi: Roi  # the crop the landmarks came from


def sigmoid(x: float) -> float:
    """Logistic function of a logit clipped to +-RAW_SCORE_LIMIT (MediaPipe's score clipping)."""
    return 1.0 / (1.0 + math.exp(-min(max(float(x), -det.RAW_SCORE_LIMIT), det.RAW_SCORE_LIMIT)))


class FacePipeline:
    """Stateless per-frame steps: ``detect`` (BlazeFace, all faces), ``landmarks`` (FaceMesh in a ROI)."""

    def __init__(self, backend: InferenceBackend, min_score: float = 0.5, nms_iou: float = 0.3) -> None:
        self.backend = backend
        self.min_score = float(min_score)
        self.nms_iou = float(nms_iou)
        self.anchors = det.ssd_anchors()

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        """All faces scoring above ``min_score`` after weighted NMS, best score first, in frame pixels."""
        rgb, lb = det.letterbox(frame_bgr)
        reg, logits = self.backend.detector(det.to_input_tensor(rgb, -1.0, 1.0))
        boxes, kps, scores = det.decode(reg, logits, self.anchors, self.min_score)
        boxes, kps, scores = det.weighted_nms(boxes, kps, scores, self.nms_iou)
        return det.detections_in_frame(boxes, kps, scores, lb)

    def landmarks(self, frame_bgr: np.ndarray, roi: Roi) -> MeshResult:
        patch = roi_mod.crop(frame_bgr, roi)
        raw, logit = self.backend.mesh(det.to_input_tensor(patch, 0.0, 1.0))
        return MeshResult(roi_mod.project_landmarks(raw, roi), sigmoid(logit), roi)
