"""Shared per-frame result of the face stage (models -> dms).

Coordinates are in pixels of the frame that was passed in (x to the right, y down). Landmark z is in the
same pixel scale as x (FaceMesh's relative depth scaled like x), negative towards the camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# FaceMesh (468 points) indices, in dlib order p1..p6 for each eye (corner, two upper, corner, two lower),
# measured against dlib-68 on astronaut.png (see shared docs/vision-notes.md section 4).
RIGHT_EYE_IDX: tuple[int, ...] = (33, 160, 158, 133, 153, 144)  # subject's right eye = image left
LEFT_EYE_IDX: tuple[int, ...] = (362, 385, 387, 263, 373, 380)
# Inner lips ordered: left corner, three upper points left to right, right corner, three lower points left to
# right, so the paper's pairs (p12,p16), (p13,p17), (p14,p18) are vertical opposites.
INNER_MOUTH_IDX: tuple[int, ...] = (78, 82, 13, 312, 308, 87, 14, 317)
NUM_MESH_LANDMARKS = 468
NUM_REFINED_LANDMARKS = 478  # MediaPipe's refined convention: 468 mesh + 5 right-eye + 5 left-eye iris points


@dataclass(frozen=True)
class FrameResult:
    """What the face stage found in one frame.

    ``face_present`` False is the explicit "no face" result: every array field is then None and
    ``reason`` says why ("no face detected", "face lost", "invalid frame: ...").
    """

    face_present: bool
    num_faces: int  # faces the detector saw in this frame (0 when it did not run and tracking held)
    box_xyxy: np.ndarray | None = None  # (4,) float64 px: x0, y0, x1, y1 of the driver's face
    detector_score: float | None = None  # BlazeFace score in [0, 1]; None when the face was tracked
    presence_score: float | None = None  # FaceMesh face-presence probability in [0, 1]
    # (478, 3) float64 px with eye refinement (MediaPipe's refined convention: 468 mesh points, 468-472 the iris of
    # the subject's right eye = image left, 473-477 the left iris; centre then four rim points), else (468, 3)
    landmarks: np.ndarray | None = None
    detector_ran: bool = False  # True when BlazeFace ran on this frame
    reason: str | None = None  # why there is no face (None when face_present)
    # (2, 2) float64 px iris centres (row 0 the subject's right eye = image left, row 1 the left eye) when the
    # face stage refined the eyes with the iris model; None otherwise
    iris_px: np.ndarray | None = None
    frame_wh: tuple[int, int] | None = None  # (width, height) px of the frame the landmarks refer to
    # (4, 4) float64: the face pose as FaceLandmarker's facial_transformation_matrixes (MediaPipe's canonical face
    # model, cm, -> camera space, cm: x right, y up, z towards the viewer; the face at negative z), fitted by the
    # face stage (dms.face_geometry) under its camera ([face] camera_fov_deg); NaN when the fit is undefined
    face_transform: np.ndarray | None = None
    # (P, 3) float64 cm: the landmarks in the canonical model's frame (x = subject's left, y up, z out of the face),
    # MediaPipe's metric face mesh; None without a fit
    metric_landmarks_cm: np.ndarray | None = None
    pose_reason: str | None = None  # why face_transform is NaN (None when fitted or not computed)

    @property
    def landmarks_norm(self) -> np.ndarray | None:
        """Landmarks normalised like MediaPipe's NormalizedLandmark: x / width, y / height, z / width."""
        if self.landmarks is None or self.frame_wh is None:
            return None
        w, h = self.frame_wh
        out: np.ndarray = self.landmarks / np.array([w, h, w], dtype=np.float64)
        return out

    def _refined(self, index: tuple[int, ...] | slice) -> np.ndarray | None:
        if self.landmarks is None or len(self.landmarks) != NUM_REFINED_LANDMARKS:
            return None
        pts: np.ndarray = self.landmarks[list(index) if isinstance(index, tuple) else index, :2].copy()
        return pts

    @property
    def lips_px(self) -> np.ndarray | None:
        """(80, 2) px: the refined lip contours in MediaPipe's order (LIPS_TO_MESH below);
        None without refinement."""
        return self._refined(LIPS_TO_MESH)

    @property
    def right_eye_contour_px(self) -> np.ndarray | None:
        """(71, 2) px: eyelids, halos and brow of the subject's right eye (RIGHT_EYE_CONTOUR_TO_MESH below)."""
        return self._refined(RIGHT_EYE_CONTOUR_TO_MESH)

    @property
    def left_eye_contour_px(self) -> np.ndarray | None:
        """(71, 2) px, the subject's left eye (LEFT_EYE_CONTOUR_TO_MESH below)."""
        return self._refined(LEFT_EYE_CONTOUR_TO_MESH)

    @property
    def right_iris_px(self) -> np.ndarray | None:
        """(5, 2) px: centre then four rim points of the subject's right iris (landmarks 468-472)."""
        return self._refined(slice(468, 473))

    @property
    def left_iris_px(self) -> np.ndarray | None:
        """(5, 2) px, the left iris (landmarks 473-477)."""
        return self._refined(slice(473, 478))

    @property
    def right_eye(self) -> np.ndarray | None:
        """(6, 2) px, dlib order p1..p6."""
        return None if self.landmarks is None else self.landmarks[list(RIGHT_EYE_IDX), :2]

    @property
    def left_eye(self) -> np.ndarray | None:
        """(6, 2) px, dlib order p1..p6."""
        return None if self.landmarks is None else self.landmarks[list(LEFT_EYE_IDX), :2]

    @property
    def inner_mouth(self) -> np.ndarray | None:
        """(8, 2) px: left corner, upper L->R, right corner, lower L->R."""
        return None if self.landmarks is None else self.landmarks[list(INNER_MOUTH_IDX), :2]

    @staticmethod
    def no_face(reason: str, num_faces: int = 0, detector_ran: bool = False) -> FrameResult:
        return FrameResult(face_present=False, num_faces=num_faces, detector_ran=detector_ran, reason=reason)

# The 71 mesh points of each eye that the iris model (models/iris.py) and the attention mesh's eye sub-network
# (models/attention_mesh.py) refine, in their output order: eyelids, two halo rings, brow.
RIGHT_EYE_CONTOUR_TO_MESH: tuple[int, ...] = (
    33, 7, 163, 144, 145, 153, 154, 155, 133,
    246, 161, 160, 159, 158, 157, 173,
    130, 25, 110, 24, 23, 22, 26, 112, 243,
    247, 30, 29, 27, 28, 56, 190,
    226, 31, 228, 229, 230, 231, 232, 233, 244,
    113, 225, 224, 223, 222, 221, 189,
    35, 124, 46, 53, 52, 65,
    143, 111, 117, 118, 119, 120, 121, 128, 245,
    156, 70, 63, 105, 66, 107, 55, 193,
)  # fmt: skip
LEFT_EYE_CONTOUR_TO_MESH: tuple[int, ...] = (
    263, 249, 390, 373, 374, 380, 381, 382, 362,
    466, 388, 387, 386, 385, 384, 398,
    359, 255, 339, 254, 253, 252, 256, 341, 463,
    467, 260, 259, 257, 258, 286, 414,
    446, 261, 448, 449, 450, 451, 452, 453, 464,
    342, 445, 444, 443, 442, 441, 413,
    265, 353, 276, 283, 282, 295,
    372, 340, 346, 347, 348, 349, 350, 357, 465,
    383, 300, 293, 334, 296, 336, 285, 417,
)  # fmt: skip
# The 80 lip-contour points of the attention mesh's lips sub-network, in its output order (MediaPipe's table).
LIPS_TO_MESH: tuple[int, ...] = (
    61, 146, 91, 181, 84, 17, 314, 405, 321, 375, 291,
    185, 40, 39, 37, 0, 267, 269, 270, 409,
    78, 95, 88, 178, 87, 14, 317, 402, 318, 324, 308,
    191, 80, 81, 82, 13, 312, 311, 310, 415,
    76, 77, 90, 180, 85, 16, 315, 404, 320, 307, 306,
    184, 74, 73, 72, 11, 302, 303, 304, 408,
    62, 96, 89, 179, 86, 15, 316, 403, 319, 325, 292,
    183, 42, 41, 38, 12, 268, 271, 272, 407,
)  # fmt: skip
