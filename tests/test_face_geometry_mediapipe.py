"""Agreement with MediaPipe's own face geometry (item 6b of issue 21): MediaPipe's FaceGeometryPipelineCalculator
(mediapipe 0.10.21 in the benchmark venv, ``bench/mediapipe_geometry_reference.py``) and dms/face_geometry.py on the
same landmarks, synthetic and from a sample clip. Skipped without the venv (``python -m bench face`` creates it);
CI needs no mediapipe."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from dms.face_geometry import DATA_PATH, face_geometry, pose_angles_deg, project_face, rotation_from_angles

ROOT = Path(__file__).resolve().parents[1]
MP_PYTHON = ROOT / ".cache" / "venv-bench-mediapipe" / "bin" / "python"
pytestmark = pytest.mark.skipif(not MP_PYTHON.exists(), reason="needs the MediaPipe benchmark venv (bench face)")


def _mediapipe_transforms(faces_px: np.ndarray, wh: tuple[int, int], tmp: Path) -> np.ndarray:
    w, h = wh
    src, dst = tmp / "in.npz", tmp / "out.npz"
    np.savez(src, landmarks=faces_px[:, :468] / np.array([w, h, w]), frame_wh=np.array(wh), data=DATA_PATH.read_text())
    script = ROOT / "bench" / "mediapipe_geometry_reference.py"
    subprocess.run([str(MP_PYTHON), str(script), str(src), str(dst)], check=True, capture_output=True, timeout=300)
    out: np.ndarray = np.load(dst)["transforms"]
    return out


def _angles(t: np.ndarray) -> np.ndarray:
    return np.stack(pose_angles_deg(t[:, :3, :3] / np.linalg.norm(t[:, :3, 0], axis=1)[:, None, None]), axis=1)


def test_synthetic_and_real_landmarks_give_mediapipes_transform(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    w, h = 1280, 720
    faces = []
    for _ in range(20):
        rot = rotation_from_angles(rng.uniform(-50, 50), rng.uniform(-25, 25), rng.uniform(-15, 15))
        lm = project_face(rot, (rng.uniform(-15, 15), rng.uniform(-8, 8), -rng.uniform(40, 90)), (w, h))
        faces.append(lm + rng.normal(0.0, 1.0, lm.shape))
    synth = np.asarray(faces)
    mp = _mediapipe_transforms(synth, (w, h), tmp_path)
    ours = face_geometry(synth, (w, h)).transform
    assert mp.shape == (20, 4, 4)
    np.testing.assert_allclose(ours, mp, atol=2e-3)  # MediaPipe solves in float32 (measured max 2.4e-4)
    np.testing.assert_allclose(_angles(ours), _angles(mp.astype(np.float64)), atol=0.01)  # measured 1.6e-4 deg

    # the attention mesh's landmarks of a sample clip (what the pipeline really feeds the fit)
    import cv2

    from dms.face import FaceStage, FaceStageConfig

    stage = FaceStage(FaceStageConfig(), device="cpu")
    cap = cv2.VideoCapture(str(ROOT / "sample_videos" / "bbaf2n.mpg"))
    real = []
    for _ in range(15):
        ok, frame = cap.read()
        assert ok
        res = stage.process(frame)
        assert res.landmarks is not None and res.face_transform is not None
        real.append(res.landmarks)
        fw, fh = res.frame_wh or (0, 0)
    cap.release()
    lms = np.asarray(real)
    mp_real = _mediapipe_transforms(lms, (fw, fh), tmp_path).astype(np.float64)
    ours_real = face_geometry(lms, (fw, fh)).transform
    np.testing.assert_allclose(_angles(ours_real), _angles(mp_real), atol=0.01)
    np.testing.assert_allclose(ours_real[:, :3, 3], mp_real[:, :3, 3], rtol=1e-3)
