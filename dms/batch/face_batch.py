"""Batched face stage for recorded files: the ``per_frame`` face step of many frames at once, with either
landmark model (the attention mesh, the default, or FaceMesh + iris).

In ``per_frame`` mode (``[pipeline] face_mode``) a frame's face result depends on that frame only: the detector
runs on it, the driver is chosen among its detections (no previous driver), the landmark ROI comes from the
chosen detection and, with FaceMesh and ``[face] refine_eyes``, the eye crops from its landmarks. So the frames
of a recorded file can go through each network together: the detector on all frames of a batch, then the
landmark net on every frame with a face, then (FaceMesh + iris) the iris net on both eyes of every accepted
frame. One network call per batch instead of per frame amortises the per-operator overhead of these small
networks on one core (models/batch.py; the pipelines' ``detect_batch`` / ``landmarks_batch``).

``BatchedFaceStage.process_batch(frames)`` returns, for each frame, the ``FrameResult`` that
``FaceStage.process`` gives for it right after ``FaceStage.reset()`` (what the per_frame pipeline calls): the
same decisions in the same order, on network outputs that do not depend on the batch (each network computes
every sample as in a batch of one; tests/test_face_batch.py checks both, bit for bit, on the CPU).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dms.errors import DmsError
from dms.face import FaceStage, landmark_box, prepare_frame, select_driver
from dms.face_geometry import with_geometry
from models.attention import LEFT_IRIS_SLICE, NUM_REFINED, RIGHT_IRIS_SLICE
from models.detection import Detection
from models.pipeline import MeshResult
from models.roi import Roi, roi_from_keypoints
from models.types import FrameResult


@dataclass(frozen=True)
class _Candidate:
    """A frame whose detector found a driver: the landmark net runs on ``roi``."""

    slot: int  # position in the batch
    frame: np.ndarray  # prepared BGR uint8
    roi: Roi
    num_faces: int
    score: float


class BatchedFaceStage:
    """The per_frame face step of a ``FaceStage`` (its networks, configuration and eye refiner), batched.

    Stateless between calls; the wrapped stage's tracking state is neither read nor changed."""

    def __init__(self, stage: FaceStage) -> None:
        if not self.supports(stage):
            raise DmsError(f"batched face step: landmark_model {stage.config.landmark_model!r} is not batched")
        self.stage = stage

    @staticmethod
    def supports(stage: FaceStage) -> bool:
        """Whether the batched step reproduces ``stage.process``: the attention mesh or FaceMesh (+ iris)."""
        return stage.config.landmark_model in ("attention", "facemesh")

    def _detect(self, frames: Sequence[np.ndarray]) -> list[list[Detection]]:
        return self.stage.pipeline.detect_batch(frames)

    def _landmarks(self, frames: Sequence[np.ndarray], rois: Sequence[Roi]) -> list[MeshResult]:
        return self.stage.pipeline.landmarks_batch(frames, rois)

    def process_batch(self, frames_bgr: Sequence[np.ndarray]) -> list[FrameResult]:
        """One ``FrameResult`` per input frame, in order (an invalid frame gives its ``no_face`` result)."""
        cfg = self.stage.config
        results: list[FrameResult | None] = [None] * len(frames_bgr)
        slots: list[int] = []
        prepared: list[np.ndarray] = []
        for i, raw in enumerate(frames_bgr):
            frame, reason = prepare_frame(raw)
            if frame is None:
                results[i] = FrameResult.no_face(reason or "invalid frame")
            else:
                slots.append(i)
                prepared.append(frame)

        candidates: list[_Candidate] = []
        for slot, frame, found in zip(slots, prepared, self._detect(prepared), strict=True):
            detections: list[Detection] = found[: cfg.max_faces]
            if not detections:
                results[slot] = FrameResult.no_face("no face detected", num_faces=0, detector_ran=True)
                continue
            h, w = frame.shape[:2]
            boxes = np.stack([d.box_xyxy for d in detections])
            chosen = detections[select_driver(boxes, (w, h), None, cfg)]
            roi = roi_from_keypoints(chosen.box_xyxy, chosen.keypoints)
            candidates.append(_Candidate(slot, frame, roi, len(detections), chosen.score))

        meshes = self._landmarks([c.frame for c in candidates], [c.roi for c in candidates])
        accepted: list[tuple[_Candidate, MeshResult]] = []
        for cand, mesh in zip(candidates, meshes, strict=True):
            if mesh.presence < cfg.presence_threshold:
                reason = "face not confirmed by the landmark model"
                results[cand.slot] = FrameResult.no_face(reason, cand.num_faces, True)
            else:
                accepted.append((cand, mesh))

        refiner = self.stage.refiner
        refined = (
            refiner.refine_batch([c.frame for c, _ in accepted], [m.landmarks for _, m in accepted])
            if refiner is not None
            else [None] * len(accepted)
        )
        for (cand, mesh), eyes in zip(accepted, refined, strict=True):
            h, w = cand.frame.shape[:2]
            iris_px = None if eyes is None else eyes.iris_px
            if eyes is None and len(mesh.landmarks) == NUM_REFINED:  # the attention mesh's irises (FaceStage._accept)
                iris_px = mesh.landmarks[[RIGHT_IRIS_SLICE.start, LEFT_IRIS_SLICE.start], :2].copy()
            results[cand.slot] = FrameResult(
                face_present=True,
                num_faces=cand.num_faces,
                box_xyxy=landmark_box(mesh.landmarks),
                detector_score=cand.score,
                presence_score=mesh.presence,
                landmarks=mesh.landmarks if eyes is None else eyes.landmarks_478,
                detector_ran=True,
                reason=None,
                iris_px=iris_px,
                frame_wh=(w, h),
            )
        done = [r for r in results if r is not None]
        if len(done) != len(results):  # every path above fills its slot; a gap is a bug, not bad input
            raise AssertionError("batched face stage left a frame without a result")
        return with_geometry(done, cfg.camera)  # one vectorised head-pose fit for the batch's faces
