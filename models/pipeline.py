"""Face detection and landmarks on one frame: OpenCV/numpy pre/post-processing around an inference backend.

The backend runs the two networks on NHWC float32 arrays. ``TorchBackend`` is the run-time one (the torch
ports with the converted weights); tests plug in a TFLite interpreter with the same interface (the reference).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, cast, runtime_checkable

import numpy as np
import torch
from torch import nn

from models import detection as det
from models import roi as roi_mod
from models.backend import enable_native, open_net
from models.batch import nhwc_input, run_net
from models.blazeface import BlazeFace
from models.blazeface_native import NativeBlazeFace
from models.detection import Detection
from models.loading import WEIGHTS_DIR, load_model
from models.path_choice import BLOCKS, NATIVE, TORCH, set_native_layers
from models.roi import Roi

log = logging.getLogger("hmvfas.models")


class InferenceBackend(Protocol):
    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(1, 128, 128, 3) float32 in [-1, 1] -> regressors (896, 16), logits (896,)."""
        ...

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """(1, 192, 192, 3) float32 in [0, 1] -> landmarks (468, 3) in crop px, presence logit."""
        ...


@runtime_checkable
class BatchInferenceBackend(InferenceBackend, Protocol):
    """A backend that also runs each network on N inputs in one call (models/batch.py). Each sample's outputs
    must equal what the single-input method gives for it (the batched face stage relies on it)."""

    def detector_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 128, 128, 3) float32 in [-1, 1] -> regressors (N, 896, 16), logits (N, 896)."""
        ...

    def mesh_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 192, 192, 3) float32 in [0, 1] -> landmarks (N, 468, 3) in crop px, presence logits (N,)."""
        ...


class TorchBackend:
    """BlazeFace short range and FaceMesh as torch modules (channels_last, inference mode) on one device, run
    eagerly (no TorchScript, no compiler at run time).

    ``native`` (default True): on the CPU every BlazeBlock runs as one fused native operator and the stems'
    bias + activation as another (models/native.py), built on first use; without a compiler the modules stay
    on torch's operators (one line on stderr says so). ``native_status`` tells which. With them the detector
    also has the ``native`` path (models/path_choice.py): the whole of BlazeFace as one native call
    (``NativeBlazeFace``, models/blazeface_native.py), which it starts on.

    FaceMesh is loaded on first use (``facemesh``): the face stage with the attention mesh never runs it."""

    def __init__(
        self,
        device: str | torch.device = "auto",
        weights_dir: Path = WEIGHTS_DIR,
        native: bool = True,
    ) -> None:
        self.device, self.blazeface, self.native_status = open_net("blazeface_short", device, weights_dir, native)
        self.weights_dir = weights_dir
        self.native = native
        self._facemesh: nn.Module | None = None
        self._native_detector: NativeBlazeFace | None = None
        self.detector_path = TORCH
        self.use_path("blazeface_short", self.paths("blazeface_short")[0])

    @property
    def facemesh(self) -> nn.Module:
        """FaceMesh on this backend's device (loaded, and switched to the native kernels, on first use)."""
        if self._facemesh is None:
            self._facemesh = load_model("facemesh", self.device, self.weights_dir)
            enable_native(self.native, self._facemesh)
        return self._facemesh

    def paths(self, network: str = "facemesh") -> tuple[str, ...]:
        """The paths of ``network`` (models/path_choice.py), most native first: when the native kernels loaded
        on the CPU, ``native`` (the detector only: one native call) and ``blocks`` (native blocks); ``torch``."""
        if not (self.native_status.available and self.device.type == "cpu"):
            return (TORCH,)
        return (NATIVE, BLOCKS, TORCH) if network == "blazeface_short" else (BLOCKS, TORCH)

    def use_path(self, network: str, path: str) -> None:
        """Run ``network`` ("blazeface_short" or "facemesh") on ``path`` (one of ``paths()``) from now on."""
        models = {"blazeface_short": lambda: self.blazeface, "facemesh": lambda: self.facemesh}
        if network not in models:
            raise ValueError(f"unknown network {network!r}; this backend runs {', '.join(models)}")
        if path not in self.paths(network):
            raise ValueError(f"{network}: path {path!r} not available here (only {', '.join(self.paths(network))})")
        if self.native_status.available:
            set_native_layers(models[network](), path != TORCH)
        if network == "blazeface_short":
            if path == NATIVE and self._native_detector is None:
                self._native_detector = NativeBlazeFace(cast(BlazeFace, self.blazeface))
            self.detector_path = path

    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        reg, logits = self.detector_batch(x)
        return reg[0], logits[0]

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        lm, logits = self.mesh_batch(x)
        return lm[0], float(logits[0])

    def detector_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.detector_path == NATIVE and self._native_detector is not None:
            if x.ndim != 4 or x.shape[0] == 0:
                raise ValueError(f"expected a non-empty (N, H, W, C) batch, got shape {x.shape}")
            with torch.inference_mode():  # CPU: no device move, no nn.Module call machinery
                r, lg = self._native_detector.run(nhwc_input(x, self.device))
                return r.numpy(), lg.numpy()[:, :, 0]
        reg, logit = run_net(self.blazeface, x, self.device)
        return reg, logit[:, :, 0]

    def mesh_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lm, flag = run_net(self.facemesh, x, self.device)
        return lm.reshape(lm.shape[0], -1, 3), flag.reshape(-1)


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

    def letterbox(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, det.Letterbox]:
        """The detector's input image and its letterbox (the attention pipeline uses MediaPipe's)."""
        return det.letterbox(frame_bgr)

    def detector_input(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, det.Letterbox]:
        """The detector's (1, 128, 128, 3) float32 input in [-1, 1] and its letterbox."""
        rgb, lb = self.letterbox(frame_bgr)
        return det.to_input_tensor(rgb, -1.0, 1.0), lb

    def detect(self, frame_bgr: np.ndarray) -> list[Detection]:
        """All faces scoring above ``min_score`` after weighted NMS, best score first, in frame pixels."""
        x, lb = self.detector_input(frame_bgr)
        reg, logits = self.backend.detector(x)
        boxes, kps, scores = det.decode(reg, logits, self.anchors, self.min_score)
        boxes, kps, scores = det.weighted_nms(boxes, kps, scores, self.nms_iou)
        return det.detections_in_frame(boxes, kps, scores, lb)

    def landmarks(self, frame_bgr: np.ndarray, roi: Roi) -> MeshResult:
        patch = roi_mod.crop(frame_bgr, roi)
        raw, logit = self.backend.mesh(det.to_input_tensor(patch, 0.0, 1.0))
        return MeshResult(roi_mod.project_landmarks(raw, roi), sigmoid(logit), roi)

    def detect_batch(self, frames_bgr: Sequence[np.ndarray]) -> list[list[Detection]]:
        """``detect`` of every frame, the detector run once on all of them (per frame when the backend has no
        batched form); the same detections as frame-by-frame calls."""
        if not isinstance(self.backend, BatchInferenceBackend) or not frames_bgr:
            return [self.detect(f) for f in frames_bgr]
        boxes = [self.detector_input(f) for f in frames_bgr]
        x = np.concatenate([x for x, _ in boxes])
        regs, logits = self.backend.detector_batch(x)
        out = []
        for (_, lb), reg, logit in zip(boxes, regs, logits, strict=True):
            b, k, s = det.decode(reg, logit, self.anchors, self.min_score)
            b, k, s = det.weighted_nms(b, k, s, self.nms_iou)
            out.append(det.detections_in_frame(b, k, s, lb))
        return out

    def landmarks_batch(self, frames_bgr: Sequence[np.ndarray], rois: Sequence[Roi]) -> list[MeshResult]:
        """``landmarks`` of frame i in ROI i for every i, the landmark net run once on all the crops."""
        if not isinstance(self.backend, BatchInferenceBackend) or not frames_bgr:
            return [self.landmarks(f, r) for f, r in zip(frames_bgr, rois, strict=True)]
        x = np.concatenate(
            [det.to_input_tensor(roi_mod.crop(f, r), 0.0, 1.0) for f, r in zip(frames_bgr, rois, strict=True)]
        )
        raws, logits = self.backend.mesh_batch(x)
        return [
            MeshResult(roi_mod.project_landmarks(raw, r), sigmoid(float(logit)), r)
            for raw, logit, r in zip(raws, logits, rois, strict=True)
        ]
