"""The attention face mesh in the face pipeline: one network for the 468-point mesh and the refined lips, eyes
and irises (what MediaPipe's ``face_mesh`` runs with ``refine_landmarks=True``), merged into MediaPipe's 478
landmarks and mapped back to frame pixels.

Merging follows MediaPipe's LandmarksRefinementCalculator (tensors_to_face_landmarks_with_attention.pbtxt):
start from the mesh (x, y, z); overwrite x, y of the 80 lip points and of the 2 x 71 eye points at their mesh
indices (z stays the mesh's); append the 5 + 5 iris points as indices 468-472 (the subject's right eye, image
left; MediaPipe's "left iris") and 473-477, each with z = the mean mesh z of its eye's 16 eyelid points.

The crop, ROI and projection are the FaceMesh ones (models/roi.py); ``AttentionPipeline`` is a
``FacePipeline`` whose ``landmarks`` runs this network.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, cast

import numpy as np
import torch
from torch import nn

from models import crops
from models import detection as det
from models import roi as roi_mod
from models.attention_mesh import LIPS_TO_MESH, NUM_IRIS, NUM_MESH, AttentionMesh, AttentionOutputs
from models.attention_native import NativeAttentionMesh
from models.backend import open_net
from models.iris import EYELID_POINTS, LEFT_EYE_CONTOUR_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH
from models.loading import WEIGHTS_DIR
from models.path_choice import NATIVE, PATHS, TORCH, set_native_layers
from models.pipeline import FacePipeline, InferenceBackend, MeshResult, TorchBackend, sigmoid
from models.roi import Roi

NUM_REFINED = NUM_MESH + 2 * NUM_IRIS  # 478
RIGHT_IRIS_SLICE = slice(NUM_MESH, NUM_MESH + NUM_IRIS)  # 468-472: iris of the subject's right eye (image left)
LEFT_IRIS_SLICE = slice(NUM_MESH + NUM_IRIS, NUM_REFINED)  # 473-477


class AttentionBackend(Protocol):
    def attention_mesh(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 192, 192, 3) float32 RGB in [0, 1] -> refined landmarks (N, 478, 3) in crop px and
        face-presence logits (N,)."""
        ...


def refinement_sources() -> tuple[torch.Tensor, torch.Tensor]:
    """Index tables of the merge: for each of the 478 landmarks, the row of its x, y in
    ``cat([mesh xy (468), lips (80), right eye (71), left eye (71), right iris (5), left iris (5)])`` (the refined
    point where there is one), and the (2, 16) mesh indices of each eye's eyelid points (the irises' z)."""
    source = list(range(NUM_MESH))
    offset = NUM_MESH
    for table in (LIPS_TO_MESH, RIGHT_EYE_CONTOUR_TO_MESH, LEFT_EYE_CONTOUR_TO_MESH):
        for k, idx in enumerate(table):
            source[idx] = offset + k
        offset += len(table)
    source += list(range(offset, offset + 2 * NUM_IRIS))
    lids = [RIGHT_EYE_CONTOUR_TO_MESH[:EYELID_POINTS], LEFT_EYE_CONTOUR_TO_MESH[:EYELID_POINTS]]
    return torch.tensor(source), torch.tensor(lids)


def merge_refinement(out: AttentionOutputs, sources: torch.Tensor, lids: torch.Tensor) -> torch.Tensor:
    """The network's outputs -> (N, 478, 3) landmarks in crop px (MediaPipe's refinement, module docstring);
    ``sources``, ``lids``: ``refinement_sources()``."""
    mesh = out.mesh
    n = mesh.shape[0]
    xy = torch.cat([mesh[..., :2], out.lips, out.right_eye, out.left_eye, out.right_iris, out.left_iris], dim=1)
    iris_z = mesh[:, :, 2].index_select(1, lids.reshape(-1)).view(n, 2, -1).mean(2)  # (N, 2)
    z = torch.cat([mesh[:, :, 2], iris_z.repeat_interleave(NUM_IRIS, dim=1)], dim=1)
    return torch.cat([xy.index_select(1, sources), z.unsqueeze(2)], dim=2)


class RefinedAttentionMesh(nn.Module):
    """The attention mesh with the refinement merge: (N, 3, 192, 192) RGB in [0, 1] -> (N, 478, 3) landmarks in
    crop px and the presence logits (N,)."""

    def __init__(self, mesh: AttentionMesh) -> None:
        super().__init__()
        self.mesh = mesh
        sources, lids = refinement_sources()
        self.sources: torch.Tensor
        self.register_buffer("sources", sources.to(next(mesh.parameters()).device), persistent=False)
        self.lids: torch.Tensor
        self.register_buffer("lids", lids.to(self.sources.device), persistent=False)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.mesh(x)
        return merge_refinement(out, self.sources, self.lids), out.presence_logit


class TorchAttentionBackend:
    """The attention mesh on one device (inference mode; no TorchScript, no compiler at run time), on one of the
    paths of models/path_choice.py (``use_path``; the face stage chooses by measurement): ``native``, the whole
    refined network as one native call (``NativeAttentionMesh``, models/attention_native.py); ``blocks``, the
    eager module (``RefinedAttentionMesh``, channels_last; also the reference) with native blocks; ``torch``, the
    eager module on torch's operators. ``native`` (default True) loads the native operators (models/native.py;
    ``native_status`` says whether they loaded) and starts on the ``native`` path; without them, and on CUDA,
    only ``torch`` exists. ``net`` is the module in use; every path takes any batch size."""

    def __init__(
        self,
        device: str | torch.device = "auto",
        weights_dir: Path = WEIGHTS_DIR,
        native: bool = True,
    ) -> None:
        self.device, module, self.native_status = open_net("attention_mesh", device, weights_dir, native)
        self.module = cast(AttentionMesh, module)
        self.eager: nn.Module = RefinedAttentionMesh(self.module).eval()
        self.net: nn.Module = self.eager
        self._native: NativeAttentionMesh | None = None
        self.path = TORCH
        self.use_path(self.paths()[0])

    def paths(self) -> tuple[str, ...]:
        """The paths this backend can run, most native first."""
        return PATHS if self.native_status.available and self.device.type == "cpu" else (TORCH,)

    def use_path(self, path: str) -> None:
        """Run on ``path`` (one of ``paths()``; ValueError otherwise) from now on."""
        if path not in self.paths():
            raise ValueError(f"attention mesh: path {path!r} not available here (only {', '.join(self.paths())})")
        if self.native_status.available:
            set_native_layers(self.module, path != TORCH)
        if path == NATIVE and self._native is None:
            self._native = NativeAttentionMesh(self.module, *refinement_sources()).eval()
        self.net = self._native if path == NATIVE and self._native is not None else self.eager
        self.path = path

    def attention_mesh(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.inference_mode():
            t = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)).permute(0, 3, 1, 2)
            if isinstance(self.net, NativeAttentionMesh):
                landmarks, logits = self.net.run(t)  # CPU: no device move, no nn.Module call machinery
                return landmarks.numpy(), logits.numpy()
            if self.device.type != "cpu":
                t = t.to(self.device, non_blocking=True)
            landmarks, logits = self.net(t)
            return landmarks.cpu().numpy(), logits.cpu().numpy()


@dataclass(frozen=True)
class InputCrops:
    """How a face pipeline makes its networks' inputs: natively (models/crops.py) or with OpenCV. Participants of a
    lockstep batch (dms/batch/lockstep.py) take the shared pipeline's, so that their results equal a lone stage's."""

    mesh_native: bool  # the attention mesh's rotated crop
    detector_native: bool  # the detector's letterbox


class AttentionPipeline(FacePipeline):
    """``FacePipeline`` with the attention mesh: ``landmarks`` gives (478, 3) refined landmarks in frame px.

    The networks' inputs are MediaPipe's crops (``roi.crop_mediapipe``, ``detection.letterbox_mediapipe``). When
    the torch backends run with the native kernels on the CPU, they are made natively (models/crops.py: one pass
    from the uint8 frame into the float input; the rotated mesh crop only at a vectorised kernel level):
    ``native_mesh_crops`` and ``native_detector_input`` say so; otherwise with OpenCV. ``input_crops`` sets them
    instead (backends that wrap the torch ones: the lockstep's)."""

    def __init__(
        self,
        backend: InferenceBackend,
        attention: AttentionBackend,
        min_score: float = 0.5,
        nms_iou: float = 0.3,
        input_crops: InputCrops | None = None,
    ) -> None:
        super().__init__(backend, min_score, nms_iou)
        self.attention = attention
        self._input = np.empty((1, 192, 192, 3), dtype=np.float32)  # reused: one allocation, not one per frame
        if input_crops is None:
            input_crops = InputCrops(
                mesh_native=isinstance(attention, TorchAttentionBackend)
                and attention.native_status.available
                and attention.device.type == "cpu"
                and crops.mesh_native(),
                detector_native=isinstance(backend, TorchBackend)
                and backend.native_status.available
                and backend.device.type == "cpu"
                and crops.available(),
            )
        self.native_mesh_crops = input_crops.mesh_native and crops.available()
        self.native_detector_input = input_crops.detector_native and crops.available()

    @property
    def input_crops(self) -> InputCrops:
        """The crops this pipeline makes natively (``native_mesh_crops``, ``native_detector_input``)."""
        return InputCrops(self.native_mesh_crops, self.native_detector_input)

    def letterbox(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, det.Letterbox]:
        return det.letterbox_mediapipe(frame_bgr)  # detect and detect_batch: MediaPipe's letterbox

    def detector_input(self, frame_bgr: np.ndarray) -> tuple[np.ndarray, det.Letterbox]:
        if not self.native_detector_input:
            return super().detector_input(frame_bgr)
        x = np.empty((1, det.INPUT_SIZE, det.INPUT_SIZE, 3), dtype=np.float32)  # the caller keeps it (batches)
        return x, crops.detector_input(frame_bgr, x[0])

    def mesh_input(self, frame_bgr: np.ndarray, roi: Roi, out: np.ndarray) -> None:
        """The mesh's input for ``roi`` into ``out`` ((192, 192, 3) float32 RGB in [0, 1])."""
        if self.native_mesh_crops:
            crops.mesh_input(frame_bgr, roi, out)
        else:
            np.multiply(roi_mod.crop_mediapipe(frame_bgr, roi), np.float32(1.0 / 255.0), out=out)

    def landmarks(self, frame_bgr: np.ndarray, roi: Roi) -> MeshResult:
        self.mesh_input(frame_bgr, roi, self._input[0])
        raw, logits = self.attention.attention_mesh(self._input)
        return MeshResult(roi_mod.project_landmarks(raw[0], roi), sigmoid(float(logits[0])), roi)

    def landmarks_batch(self, frames_bgr: Sequence[np.ndarray], rois: Sequence[Roi]) -> list[MeshResult]:
        """``landmarks`` of frame i in ROI i for every i, the attention mesh run once on all the crops (the same
        pre-processing; a sample's outputs do not depend on the batch on the CPU, models/batch.py)."""
        if len(frames_bgr) != len(rois):
            raise ValueError(f"{len(frames_bgr)} frames but {len(rois)} ROIs")
        if not frames_bgr:
            return []
        x = np.empty((len(frames_bgr), *self._input.shape[1:]), dtype=np.float32)
        for i, (frame, roi) in enumerate(zip(frames_bgr, rois, strict=True)):
            self.mesh_input(frame, roi, x[i])
        raws, logits = self.attention.attention_mesh(x)
        return [
            MeshResult(roi_mod.project_landmarks(raw, roi), sigmoid(float(logit)), roi)
            for raw, logit, roi in zip(raws, logits, rois, strict=True)
        ]
