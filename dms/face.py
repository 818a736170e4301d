"""The face stage: BlazeFace detection, FaceMesh landmarks and MediaPipe-style tracking of one driver.

Per frame: when a face is being tracked, FaceMesh runs on the ROI predicted from the last landmarks;
BlazeFace runs on the first frame, when the face-presence score drops below ``presence_threshold`` (then on
that same frame), or every ``detect_every_n_frames`` frames. With several faces the driver is chosen by size,
centrality and continuity (IoU) with the previous driver, with a hysteresis margin so the choice stays stable;
on a periodic check a confidently tracked driver that the detector misses is kept.

Landmark model (``landmark_model``): ``"attention"`` (default) is MediaPipe's attention mesh
(models/attention.py), one network for the 468-point mesh plus refined lips, eyes and irises: 478 landmarks in
MediaPipe's convention, with the detector input and crops resampled exactly as MediaPipe does (its face_mesh with
``refine_landmarks=True``, within 0.5 px). ``"facemesh"`` is FaceMesh, and with ``refine_eyes`` the iris landmark
model refines its eye contours (71 points per eye, written into the 468 landmarks; models/iris.py) and appends
the iris points (478 landmarks, as MediaPipe's older iris graph); the tracking ROI and the face box come from the
unrefined mesh, so that refinement never changes which face is tracked.

``detect_for_video(frame, timestamp_ms)`` is the MediaPipe-style entry point (``FaceLandmarker.detect_for_video``):
it tracks across calls and requires increasing timestamps.

Input frames are OpenCV BGR HxWx3 uint8. Greyscale (HxW or HxWx1) and BGRA are converted; uint16 is scaled by
1/257; float frames must be finite and are read as [0, 1] when their maximum is <= 1, else as [0, 255].
Anything else yields ``FrameResult.no_face("invalid frame: ...")``; a non-array raises ModelError.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from control.infra.tomlconfig import check, setting, toml_value
from dms.errors import DmsError
from dms.face_geometry import DEFAULT_FOV_DEG, Camera, pose_fields
from models.attention import (
    LEFT_IRIS_SLICE,
    NUM_REFINED,
    RIGHT_IRIS_SLICE,
    AttentionBackend,
    AttentionPipeline,
    InputCrops,
    TorchAttentionBackend,
)
from models.detection import Detection, iou_xyxy
from models.errors import ModelError
from models.iris import IrisBackend, IrisRefiner, TorchIrisBackend
from models.path_choice import BLOCKS, NATIVE, TORCH, NetworkPaths, PathPlan, face_paths
from models.pipeline import FacePipeline, InferenceBackend, MeshResult, TorchBackend
from models.roi import Roi, roi_from_keypoints, roi_from_landmarks, xy_bounds
from models.types import FrameResult

MIN_FRAME_SIDE_PX = 16  # smaller frames cannot hold a detectable face
MAX_FRAME_SIDE_PX = 16384  # larger frames are rejected rather than resampled
MIN_ROI_SIDE_PX = 8.0  # a tracking ROI smaller than this is dropped
# a tracking ROI larger than this many times the frame's longer side is dropped (the detector runs instead): a face
# filling the frame gives ~1.5-2; only broken landmarks give more
MAX_ROI_FRAME_RATIO = 4.0
LANDMARK_MODELS = ("attention", "facemesh")
NATIVE_KERNEL_CHOICES = ("auto", NATIVE, BLOCKS, TORCH)
# detector calls per frame of a tracking face stage, as the path choice weighs them (it re-detects only when the
# track is lost: 5 of 150 frames on the sample clips; 0.1 leaves room for harder video): one process-wide kernel
# level is chosen for the weighted sum of the networks' times (models.path_choice.decide)
TRACKING_DETECTOR_CALLS = 0.1
_IRIS_CENTRES = [RIGHT_IRIS_SLICE.start, LEFT_IRIS_SLICE.start]  # landmarks 468 and 473 of the attention mesh

log = logging.getLogger("hmvfas.dms.face")


@dataclass(frozen=True)
class FaceStageConfig:
    """Face-stage settings (TOML table ``[face]``; every key optional). The device and the torch threads are
    the pipeline's (``[pipeline] device``, ``torch_threads``, ``--device``)."""

    detect_every_n_frames: int = setting(
        30, "also run the detector every N frames while tracking (0 = only when the face is lost)", "frames", lo=0
    )
    presence_threshold: float = setting(
        0.5, "FaceMesh presence probability below which the face is lost", "1", lo=0, hi=1, lo_open=True, hi_open=True
    )
    min_detector_score: float = setting(
        0.5, "BlazeFace sigmoid score threshold", "1", lo=0.0, hi=1.0, lo_open=True, hi_open=True
    )
    nms_iou: float = setting(0.3, "weighted-NMS IoU threshold", "1", lo=0.0, hi=1.0, lo_open=True, hi_open=True)
    max_faces: int = setting(4, "consider at most this many detections (best scores) when choosing the driver", lo=1)
    weight_size: float = setting(1.0, "driver choice: weight of sqrt(area) relative to the largest face", "1", lo=0.0)
    weight_centre: float = setting(
        0.5, "driver choice: weight of closeness to the frame centre (1 centre, 0 corner)", "1", lo=0.0
    )
    weight_continuity: float = setting(2.0, "driver choice: weight of IoU with the previous driver's box", "1", lo=0.0)
    switch_margin: float = setting(
        0.3, "hysteresis: a new face must beat the continuing driver's score by this much", "1", lo=0.0
    )
    continuity_min_iou: float = setting(
        0.2, "IoU with the previous driver above which a detection is the same face", "1", lo=0.0, hi=1.0, hi_open=True
    )
    landmark_model: str = setting(
        "attention",
        "attention: MediaPipe's attention mesh, 478 refined landmarks from one network (MediaPipe's"
        " refine_landmarks=True) | facemesh: FaceMesh (468) plus, with refine_eyes, the iris model on both eyes",
        choices=LANDMARK_MODELS,
    )
    refine_eyes: bool = setting(
        True, "facemesh only: refine the eye contours with MediaPipe's iris model (eyelids follow blinks)"
    )
    native_kernels: bool | str = setting(
        "auto",
        "CPU path of the face networks (models/path_choice.py): auto = the fastest, timed at first use on this"
        " machine and cached with the native build | native (or true) = the attention mesh as one native operator,"
        " the other networks' blocks on the native kernels | blocks = the eager modules with native blocks |"
        " torch (or false) = torch's operators only",
        choices=NATIVE_KERNEL_CHOICES,
    )
    camera_fov_deg: float = setting(
        DEFAULT_FOV_DEG,
        "head pose: the camera's vertical field of view (MediaPipe's face-geometry camera: 63)",
        "deg",
        lo=1.0,
        hi=179.0,
    )
    camera_focal_px: float = setting(
        0.0, "head pose: the camera's focal length (0 = from camera_fov_deg)", "px", lo=0.0
    )

    @property
    def camera(self) -> Camera:
        """The pinhole camera of the head-pose fit (dms.face_geometry)."""
        return Camera(self.camera_fov_deg, self.camera_focal_px)

    @property
    def forced_path(self) -> str | None:
        """The path ``native_kernels`` forces (None for "auto": chosen by measurement)."""
        value = self.native_kernels
        if isinstance(value, bool):
            return NATIVE if value else TORCH
        return None if value == "auto" else value

    def __post_init__(self) -> None:
        check(self, DmsError, "face.")


def prepare_frame(frame: object) -> tuple[np.ndarray | None, str | None]:
    """(BGR uint8 contiguous frame, None) or (None, reason) for a frame that cannot be used."""
    # lazy: loads OpenCV (start-up time)
    import cv2

    if not isinstance(frame, np.ndarray):
        raise ModelError(f"frame must be a numpy array (OpenCV BGR HxWx3 uint8), got {type(frame).__name__}")
    if frame.size == 0:
        return None, f"invalid frame: empty (shape {frame.shape})"
    if frame.ndim == 3 and frame.shape[2] in (1, 3, 4):
        channels = frame.shape[2]
    elif frame.ndim == 2:
        channels = 1
    else:
        return None, f"invalid frame: shape {frame.shape}, expected HxWx3 BGR (or HxW greyscale)"
    h, w = frame.shape[:2]
    if min(h, w) < MIN_FRAME_SIDE_PX:
        return None, f"invalid frame: {w}x{h} px is smaller than {MIN_FRAME_SIDE_PX}x{MIN_FRAME_SIDE_PX}"
    if max(h, w) > MAX_FRAME_SIDE_PX:
        return None, f"invalid frame: {w}x{h} px is larger than {MAX_FRAME_SIDE_PX} px"
    if frame.dtype == np.uint8:
        img = frame
    elif frame.dtype == np.uint16:
        img = (frame.astype(np.uint32) * 255 + 32767) // 65535
        img = img.astype(np.uint8)
    elif np.issubdtype(frame.dtype, np.floating):
        if not np.isfinite(frame).all():
            return None, "invalid frame: non-finite (NaN or inf) pixel values"
        lo, hi = float(frame.min()), float(frame.max())
        if lo < 0.0 or hi > 255.0:
            return None, f"invalid frame: float values in [{lo:g}, {hi:g}], expected [0, 1] or [0, 255]"
        scale = 255.0 if hi <= 1.0 else 1.0
        img = np.rint(frame.astype(np.float32) * scale).astype(np.uint8)
    else:
        return None, f"invalid frame: dtype {frame.dtype}, expected uint8 (or uint16/float)"
    if channels == 1:
        img = cv2.cvtColor(img.reshape(h, w), cv2.COLOR_GRAY2BGR)
    elif channels == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(img), None


def landmark_box(landmarks: np.ndarray) -> np.ndarray:
    """(4,) axis-aligned bounds x0, y0, x1, y1 of the landmarks' x, y (px)."""
    return xy_bounds(landmarks)


def driver_scores(
    boxes: np.ndarray, frame_wh: tuple[int, int], previous_box: np.ndarray | None, config: FaceStageConfig
) -> np.ndarray:
    """Score of each candidate (K, 4) box as the driver: size (sqrt area relative to the largest), centrality
    (1 at the frame centre, 0 at a corner) and IoU with the previous driver's box, weighted by the config."""
    w, h = frame_wh
    sides = np.sqrt(np.clip(boxes[:, 2] - boxes[:, 0], 0, None) * np.clip(boxes[:, 3] - boxes[:, 1], 0, None))
    size = sides / max(float(sides.max()), 1e-9)
    centres = (boxes[:, :2] + boxes[:, 2:]) / 2.0
    dist = np.hypot(centres[:, 0] - w / 2.0, centres[:, 1] - h / 2.0) / (0.5 * math.hypot(w, h))
    centre = 1.0 - np.clip(dist, 0.0, 1.0)
    cont = iou_xyxy(previous_box, boxes) if previous_box is not None else np.zeros(len(boxes))
    total: np.ndarray = config.weight_size * size + config.weight_centre * centre + config.weight_continuity * cont
    return total


def select_driver(
    boxes: np.ndarray, frame_wh: tuple[int, int], previous_box: np.ndarray | None, config: FaceStageConfig
) -> int:
    """Index of the driver among (K >= 1, 4) boxes. The face continuing the previous driver (IoU >=
    continuity_min_iou) is kept unless another beats its score by more than switch_margin."""
    scores = driver_scores(boxes, frame_wh, previous_box, config)
    best = int(np.argmax(scores))
    if previous_box is None:
        return best
    ious = iou_xyxy(previous_box, boxes)
    same = int(np.argmax(ious))
    if ious[same] >= config.continuity_min_iou and scores[best] <= scores[same] + config.switch_margin:
        return same
    return best


class FaceStage:
    """Detect-or-track face stage for one video stream. Not thread-safe; one instance per stream."""

    def __init__(
        self,
        config: FaceStageConfig | None = None,
        device: str | None = None,
        backend: InferenceBackend | None = None,
        iris_backend: IrisBackend | None = None,
        attention_backend: AttentionBackend | None = None,
        per_frame: bool = False,
        input_crops: InputCrops | None = None,
    ) -> None:
        """``device``: torch device of the networks (default auto); ``backend`` replaces the torch networks (tests).
        ``per_frame``: the caller resets the stage before every frame (``[pipeline] face_mode = "per_frame"``), so
        the detector runs on every frame; the path choice weighs it so (else ``TRACKING_DETECTOR_CALLS``).
        ``iris_backend`` replaces the torch iris net when ``config.refine_eyes``; by default ``backend`` is used
        when it has an ``iris`` method, else the torch iris net on the face networks' device.
        ``attention_backend`` likewise replaces the torch attention mesh (``landmark_model = "attention"``).
        ``input_crops``: which network inputs the attention pipeline makes natively (default: decided from its
        backends; the lockstep's participants take the shared stage's, ``pipeline.input_crops``)."""
        self.config = config or FaceStageConfig()
        self.per_frame = per_frame
        own_networks = backend is None
        native = self.config.forced_path != TORCH
        if backend is None:
            backend = TorchBackend(device or "auto", native=native)
        self.backend = backend
        self.refiner: IrisRefiner | None = None
        self.pipeline: FacePipeline
        if self.config.landmark_model == "attention":
            if attention_backend is None:
                attention_backend = TorchAttentionBackend(
                    getattr(backend, "device", None) or device or "auto", native=native
                )
            self.pipeline = AttentionPipeline(
                backend, attention_backend, self.config.min_detector_score, self.config.nms_iou, input_crops
            )
        elif self.config.refine_eyes:
            if iris_backend is None and callable(getattr(backend, "iris", None)):
                iris_backend = backend  # type: ignore[assignment]
            if iris_backend is None:
                iris_backend = TorchIrisBackend(getattr(backend, "device", None) or device or "auto", native=native)
            self.refiner = IrisRefiner(iris_backend)
        if self.config.landmark_model != "attention":
            self.pipeline = FacePipeline(backend, self.config.min_detector_score, self.config.nms_iou)
        self.path_plan: PathPlan | None = self._choose_paths()
        if own_networks:
            self._warm_up()
        self.reset()

    def network_paths(self) -> list[NetworkPaths]:
        """This stage's torch networks (those of models.pipeline.TorchBackend, TorchAttentionBackend and
        TorchIrisBackend; injected backends of other kinds are not switched) as the path choice sees them."""
        nets: list[NetworkPaths] = []
        b = self.backend
        if isinstance(b, TorchBackend):
            nets.append(
                NetworkPaths(
                    "blazeface_short",
                    b.paths("blazeface_short"),
                    lambda p: b.use_path("blazeface_short", p),
                    b.detector,
                    (1, 128, 128, 3),
                    (-1.0, 1.0),
                    1.0 if self.per_frame else TRACKING_DETECTOR_CALLS,
                )
            )
            if self.config.landmark_model == "facemesh":
                nets.append(
                    NetworkPaths(
                        "facemesh", b.paths("facemesh"), lambda p: b.use_path("facemesh", p), b.mesh, (1, 192, 192, 3)
                    )
                )
        pipe = self.pipeline
        if isinstance(pipe, AttentionPipeline) and isinstance(pipe.attention, TorchAttentionBackend):
            att = pipe.attention
            nets.append(NetworkPaths("attention_mesh", att.paths(), att.use_path, att.attention_mesh, (1, 192, 192, 3)))
        iris = self.refiner.backend if self.refiner is not None else None
        if isinstance(iris, TorchIrisBackend):
            nets.append(NetworkPaths("iris_landmark", iris.paths(), iris.use_path, iris.iris, (2, 64, 64, 3)))
        return nets

    def _choose_paths(self) -> PathPlan | None:
        """Put every torch network on its path (``face.native_kernels``; "auto": models.path_choice measures or
        reads the cache) and log which and why (debug level: ``hmvfas -v``)."""
        nets = self.network_paths()
        if not nets:
            return None
        setting = f"face.native_kernels = {toml_value(self.config.native_kernels)}"
        plan = face_paths(nets, self.config.forced_path, setting)
        b = self.backend
        if plan.source == "only path" and isinstance(b, TorchBackend):
            why = "CUDA" if b.device.type != "cpu" else f"native kernels unavailable: {b.native_status.reason}"
            plan = dataclasses.replace(plan, detail=why)
        if plan.source == "measured" and plan.measure_s is not None:
            log.debug("timed the face networks' paths in %.1f s", plan.measure_s)
        for line in plan.describe():
            log.debug("%s", line)
        return plan

    def path_record(self) -> dict[str, Any] | None:
        """``summary.json``'s ``face_stage`` record: which path each network runs on and why (None with injected
        backends only)."""
        return None if self.path_plan is None else self.path_plan.record()

    def _warm_up(self, runs: int = 3) -> None:
        """Run every network a few times on a blank frame, so that one-off costs (first-call allocations, the
        traced graphs' profiling runs; ~100 ms) are paid here and not on the first real frame."""
        blank = np.zeros((240, 320, 3), np.uint8)
        roi = Roi(160.0, 120.0, 200.0, 0.0)
        for _ in range(runs):
            self.pipeline.detect(blank)
            mesh = self.pipeline.landmarks(blank, roi)
            if self.refiner is not None:
                self.refiner.refine(blank, mesh.landmarks[:468])

    def reset(self) -> None:
        """Forget the tracked face and the driver (start of a new stream)."""
        self._roi: Roi | None = None
        self._driver_box: np.ndarray | None = None
        self._since_detect = 0
        self._last_timestamp_ms: int | None = None

    def detect_for_video(self, frame_bgr: np.ndarray, timestamp_ms: int) -> FrameResult:
        """MediaPipe-style video entry point (``FaceLandmarker.detect_for_video``): ``process`` with tracking
        across calls; ``timestamp_ms`` must increase from call to call (ModelError otherwise; ``reset`` starts a
        new stream). Returns the driver's box, scores, landmarks (478 with eye refinement, px and normalised via
        ``FrameResult.landmarks_norm``), eye and lip contours and irises (see ``FrameResult``)."""
        if isinstance(timestamp_ms, bool) or not isinstance(timestamp_ms, int | np.integer):
            raise ModelError(f"timestamp_ms must be an integer, got {timestamp_ms!r}")
        if self._last_timestamp_ms is not None and timestamp_ms <= self._last_timestamp_ms:
            raise ModelError(
                f"timestamp_ms must increase: {timestamp_ms} after {self._last_timestamp_ms} (reset() for a new video)"
            )
        self._last_timestamp_ms = int(timestamp_ms)
        return self.process(frame_bgr)

    @property
    def tracking_roi(self) -> Roi | None:
        """The ROI FaceMesh will use on the next frame (None when the detector must run)."""
        return self._roi

    def process(self, frame_bgr: np.ndarray) -> FrameResult:
        frame, reason = prepare_frame(frame_bgr)
        if frame is None:
            return FrameResult.no_face(reason or "invalid frame")
        h, w = frame.shape[:2]
        cfg = self.config
        tracked: MeshResult | None = None
        if self._roi is not None:
            mesh = self.pipeline.landmarks(frame, self._roi)
            if mesh.presence >= cfg.presence_threshold:
                tracked = mesh
        self._since_detect += 1
        periodic = cfg.detect_every_n_frames > 0 and self._since_detect >= cfg.detect_every_n_frames
        if tracked is not None and not periodic:
            return self._accept(frame, tracked, num_faces=0, detector_ran=False, score=None)

        detections = self.pipeline.detect(frame)[: cfg.max_faces]
        self._since_detect = 0
        boxes = np.stack([d.box_xyxy for d in detections]) if detections else np.zeros((0, 4))
        if tracked is not None:
            tracked_box = landmark_box(tracked.landmarks)
            overlap = iou_xyxy(tracked_box, boxes) if detections else np.zeros(0)
            if not detections or float(overlap.max()) < cfg.continuity_min_iou:
                # periodic check: the detector missed the confidently tracked driver; keep it (count it too)
                return self._accept(frame, tracked, len(detections) + 1, True, None)
        if not detections:
            self._lose()
            return FrameResult.no_face("no face detected", num_faces=0, detector_ran=True)
        previous = tracked_box if tracked is not None else self._driver_box
        chosen: Detection = detections[select_driver(boxes, (w, h), previous, cfg)]
        if tracked is not None and iou_xyxy(tracked_box, chosen.box_xyxy[None])[0] >= cfg.continuity_min_iou:
            # the periodic check confirmed the tracked driver: keep the (more precise) landmark-based ROI
            return self._accept(frame, tracked, len(detections), True, chosen.score)
        mesh = self.pipeline.landmarks(frame, roi_from_keypoints(chosen.box_xyxy, chosen.keypoints))
        if mesh.presence < cfg.presence_threshold:
            self._lose()
            return FrameResult.no_face("face not confirmed by the landmark model", len(detections), True)
        return self._accept(frame, mesh, len(detections), True, chosen.score)

    def _lose(self) -> None:
        self._roi = None

    def _accept(
        self,
        frame: np.ndarray,
        mesh: MeshResult,
        num_faces: int,
        detector_ran: bool,
        score: float | None,
    ) -> FrameResult:
        box = landmark_box(mesh.landmarks)
        self._driver_box = box
        roi = roi_from_landmarks(mesh.landmarks, box_xyxy=box)
        h, w = frame.shape[:2]
        inside = -roi.size / 2 < roi.cx < w + roi.size / 2 and -roi.size / 2 < roi.cy < h + roi.size / 2
        fits = MIN_ROI_SIDE_PX <= roi.size <= MAX_ROI_FRAME_RATIO * max(w, h)
        self._roi = roi if fits and inside else None
        landmarks, iris_px = mesh.landmarks, None
        if len(landmarks) == NUM_REFINED:  # the attention mesh: irises at 468 (right eye) and 473 (left eye)
            iris_px = landmarks[_IRIS_CENTRES, :2]  # a new array (fancy indexing copies)
        if self.refiner is not None:
            refined = self.refiner.refine(frame, mesh.landmarks)
            if refined is not None:
                landmarks, iris_px = refined.landmarks_478, refined.iris_px
        # the head pose as dms.face_geometry.with_geometry would add it, without building the result twice
        transform, metric, pose_reason = pose_fields(landmarks, (w, h), self.config.camera)
        return FrameResult(
            face_present=True,
            num_faces=num_faces,
            box_xyxy=box,
            detector_score=score,
            presence_score=mesh.presence,
            landmarks=landmarks,
            detector_ran=detector_ran,
            reason=None,
            iris_px=iris_px,
            frame_wh=(w, h),
            face_transform=transform,
            metric_landmarks_cm=metric,
            pose_reason=pose_reason,
        )
