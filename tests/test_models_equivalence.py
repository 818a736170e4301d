"""Torch ports vs the reference TFLite interpreter (ai-edge-litert, test-only) on real images and frames:
raw outputs within 1e-3 relative (to the output's largest magnitude), end-to-end landmarks within 0.5 px."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from models import convert
from models import detection as det
from models import roi as roi_mod
from models.device import configure_threads
from models.litert import LiteRtBackend
from models.pipeline import FacePipeline, TorchBackend
from tests.data_paths import face_clips, face_images, shared_available

RTOL = 1e-3
LANDMARK_TOL_PX = 0.5


def _frames() -> list[tuple[str, np.ndarray]]:
    frames = [(p.stem if p.stem == "astronaut" else p.name, cv2.imread(str(p))) for p in face_images()]
    for p in face_clips():
        cap = cv2.VideoCapture(str(p))
        k = 0
        while True:
            ok, f = cap.read()
            if not ok:
                break
            if k in (0, 37, 74):  # three frames per clip keep the test fast
                frames.append((f"{p.name}#{k}", f))
            k += 1
        cap.release()
    assert all(f is not None for _, f in frames)
    return frames


@pytest.fixture(scope="module")
def backends() -> tuple[TorchBackend, LiteRtBackend]:
    configure_threads(1)  # the suite shares two cores; one thread avoids OpenMP spinning under contention
    return TorchBackend("cpu"), LiteRtBackend(convert.extract_tflite())


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, np.ndarray]]:
    return _frames()


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-6))


def test_raw_outputs_match_reference(backends, frames):
    torch_b, ref = backends
    worst = {"regressors": 0.0, "logits": 0.0, "landmarks": 0.0, "presence": 0.0}
    rng = np.random.default_rng(0)
    inputs = [(name, f) for name, f in frames] + [("noise", rng.integers(0, 256, (240, 320, 3), dtype=np.uint8))]
    for _name, frame in inputs:
        rgb, _ = det.letterbox(frame)
        x = det.to_input_tensor(rgb, -1.0, 1.0)
        (r1, c1), (r2, c2) = torch_b.detector(x), ref.detector(x)
        worst["regressors"] = max(worst["regressors"], _rel(r1, r2))
        worst["logits"] = max(worst["logits"], _rel(c1, c2))
        # FaceMesh on a centred crop of the frame
        h, w = frame.shape[:2]
        patch = roi_mod.crop(frame, roi_mod.Roi(w / 2, h / 2, 0.6 * min(h, w), 0.1))
        x = det.to_input_tensor(patch, 0.0, 1.0)
        (l1, p1), (l2, p2) = torch_b.mesh(x), ref.mesh(x)
        worst["landmarks"] = max(worst["landmarks"], _rel(l1, l2))
        worst["presence"] = max(worst["presence"], abs(p1 - p2) / max(abs(p2), 1.0))
    assert max(worst.values()) < RTOL, worst


def test_end_to_end_landmarks_match_reference(backends, frames):
    torch_b, ref = backends
    ours, theirs = FacePipeline(torch_b), FacePipeline(ref)
    compared = 0
    for name, frame in frames:
        d1, d2 = ours.detect(frame), theirs.detect(frame)
        assert len(d1) == len(d2), name
        for a, b in zip(d1, d2, strict=True):
            assert abs(a.score - b.score) < 1e-3, name
            np.testing.assert_allclose(a.box_xyxy, b.box_xyxy, atol=0.05, err_msg=name)
            roi = roi_mod.roi_from_keypoints(a.box_xyxy, a.keypoints)
            m1, m2 = ours.landmarks(frame, roi), theirs.landmarks(frame, roi)
            assert abs(m1.presence - m2.presence) < 1e-3, name
            err = float(np.abs(m1.landmarks - m2.landmarks).max())
            assert err < LANDMARK_TOL_PX, (name, err)
            compared += 1
    # every clip frame plus the astronaut (7 on a bare clone) and, with the research data, several dlib faces
    assert compared >= (20 if shared_available("images") else 7)
