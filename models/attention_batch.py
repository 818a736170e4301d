"""The steps of ``AttentionPipeline`` (models/attention.py) on many frames at once: the detector on every frame
of a batch in one call, the attention mesh on every crop of a batch in one call.

Each function gives what the pipeline's one-frame method gives for each frame (same pre-processing: MediaPipe's
letterbox for the detector, MediaPipe's crop for the mesh, the same float32 scaling), with the networks run
once per batch (models/batch.py: a sample's outputs do not depend on the batch on the CPU). A detector backend
without a batched form runs frame by frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models import detection as det
from models import roi as roi_mod
from models.attention import AttentionPipeline
from models.detection import Detection
from models.pipeline import BatchInferenceBackend, MeshResult, sigmoid
from models.roi import Roi

MESH_INPUT = 192  # the attention mesh's input side (px)


def detect_batch(pipeline: AttentionPipeline, frames_bgr: Sequence[np.ndarray]) -> list[list[Detection]]:
    """``pipeline.detect`` of every frame, the detector run once on all of them."""
    if not isinstance(pipeline.backend, BatchInferenceBackend) or not frames_bgr:
        return [pipeline.detect(f) for f in frames_bgr]
    boxes = [det.letterbox_mediapipe(f) for f in frames_bgr]
    x = np.concatenate([det.to_input_tensor(rgb, -1.0, 1.0) for rgb, _ in boxes])
    regs, logits = pipeline.backend.detector_batch(x)
    out = []
    for (_, lb), reg, logit in zip(boxes, regs, logits, strict=True):
        b, k, s = det.decode(reg, logit, pipeline.anchors, pipeline.min_score)
        b, k, s = det.weighted_nms(b, k, s, pipeline.nms_iou)
        out.append(det.detections_in_frame(b, k, s, lb))
    return out


def landmarks_batch(
    pipeline: AttentionPipeline, frames_bgr: Sequence[np.ndarray], rois: Sequence[Roi]
) -> list[MeshResult]:
    """``pipeline.landmarks`` of frame i in ROI i for every i, the attention mesh run once on all the crops."""
    if len(frames_bgr) != len(rois):
        raise ValueError(f"{len(frames_bgr)} frames but {len(rois)} ROIs")
    if not frames_bgr:
        return []
    x = np.empty((len(frames_bgr), MESH_INPUT, MESH_INPUT, 3), dtype=np.float32)
    for i, (frame, roi) in enumerate(zip(frames_bgr, rois, strict=True)):
        np.multiply(roi_mod.crop_mediapipe(frame, roi), np.float32(1.0 / 255.0), out=x[i])
    raws, logits = pipeline.attention.attention_mesh(x)
    return [
        MeshResult(roi_mod.project_landmarks(raw, roi), sigmoid(float(logit)), roi)
        for raw, logit, roi in zip(raws, logits, rois, strict=True)
    ]
