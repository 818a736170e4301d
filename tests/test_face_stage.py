"""FaceStage on the real clips and images: detection rate, driver choice, no-face frames, bad input."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from dms.errors import DmsError
from dms.face import FaceStage, FaceStageConfig, prepare_frame, select_driver
from models.device import configure_threads
from models.errors import ModelError
from models.pipeline import MeshResult
from tests.data_paths import SAMPLES, TEST_DATA, face_clips, read_frames, shared, shared_available

# One torch thread: the suite shares two cores with other jobs, and spinning OpenMP workers under
# contention make two threads ~10x slower than one.
THREADS = 1
# the shipped GRID clips (always) plus the research-only clips when the workspace has them (the demo clip with
# its covered-camera stretch is not a detection-rate clip)
CLIPS = face_clips()


@pytest.fixture(scope="module", autouse=True)
def _torch_threads() -> None:
    configure_threads(THREADS)  # process-wide, as the pipeline does from [pipeline] torch_threads


@pytest.fixture(scope="module")
def stage() -> FaceStage:
    return FaceStage(FaceStageConfig(), device="cpu")


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    img = cv2.imread(str(TEST_DATA / "astronaut.png"))
    assert img is not None
    return img


def test_clips_are_present():
    assert len(CLIPS) >= (6 if shared_available("videos") else 2)


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_detection_rate_on_every_frame(stage: FaceStage, clip: Path):
    frames = read_frames(clip)
    assert len(frames) >= 60
    stage.reset()
    results = [stage.process(f) for f in frames]
    rate = sum(r.face_present for r in results) / len(results)
    assert rate >= 0.99, f"{clip.name}: face in {rate:.1%} of {len(frames)} frames"
    # tracking: the detector runs on the first frame and then only every K frames (or when the face is lost)
    ran = [i for i, r in enumerate(results) if r.detector_ran]
    assert ran[0] == 0 and len(ran) <= len(frames) // stage.config.detect_every_n_frames + 3
    for r in results:
        if r.face_present:
            assert r.landmarks is not None and r.landmarks.shape == (478, 3)  # 468 mesh + 10 iris points
            h, w = frames[0].shape[:2]
            assert r.box_xyxy is not None
            cx, cy = (r.box_xyxy[0] + r.box_xyxy[2]) / 2, (r.box_xyxy[1] + r.box_xyxy[3]) / 2
            assert 0 <= cx <= w and 0 <= cy <= h
            assert r.presence_score is not None and r.presence_score >= stage.config.presence_threshold


@pytest.mark.parametrize("clip", CLIPS, ids=lambda p: p.name)
def test_detection_rate_detecting_every_frame(stage: FaceStage, clip: Path):
    """Without tracking (reset before every frame, as the dms pipeline's per_frame mode does): detector and
    landmark model alone find the face in >= 99 % of the frames."""
    frames = read_frames(clip)
    found = 0
    for f in frames:
        stage.reset()
        r = stage.process(f)
        assert r.detector_ran
        found += r.face_present
    assert found / len(frames) >= 0.99, f"{clip.name}: face in {found}/{len(frames)} frames"


def test_astronaut(stage: FaceStage, astronaut: np.ndarray):
    stage.reset()
    r = stage.process(astronaut)
    assert r.face_present and r.detector_ran and r.num_faces == 1
    assert r.detector_score is not None and r.detector_score > 0.8
    assert r.right_eye is not None and r.left_eye is not None and r.inner_mouth is not None
    # the image-left eye (subject's right) is left of the other eye, both above the mouth, inside the face box
    assert r.right_eye[:, 0].mean() < r.left_eye[:, 0].mean()
    assert max(r.right_eye[:, 1].mean(), r.left_eye[:, 1].mean()) < r.inner_mouth[:, 1].mean()
    x0, y0, x1, y1 = r.box_xyxy
    assert 150 < x0 < 200 and 240 < x1 < 300 and 50 < y0 < 100 and 150 < y1 < 200  # face at ~(180..270, 70..175)
    # the same image again is tracked (no detector) and lands on the same landmarks within a few px
    r2 = stage.process(astronaut)
    assert r2.face_present and not r2.detector_ran and r2.num_faces == 0
    assert np.abs(r2.landmarks[:, :2] - r.landmarks[:, :2]).max() < 6.0


def _tag_face_box(tag: Path) -> np.ndarray:
    rows = tag.read_text().split("#start")[1].split("#end")[0].split()
    xywh = np.array([[int(v) for v in row.split(":")[7:11]] for row in rows])
    x, y, w, h = np.median(xywh, axis=0)
    return np.array([x, y, x + w, y + h])


def test_second_person_does_not_steal_the_driver():
    """000009M_FTN: a second person moves in the background in the first ~50 frames. With the detector on
    every frame the driver must stay the annotated face (the .tag file's face box)."""
    clip = shared("videos", "000009M_FTN.avi")
    tag_box = _tag_face_box(clip.with_suffix(".tag"))
    stage = FaceStage(FaceStageConfig(detect_every_n_frames=1, min_detector_score=0.4), device="cpu")
    seen_two = 0
    for f in read_frames(clip):
        r = stage.process(f)
        assert r.face_present and r.detector_ran
        seen_two += r.num_faces >= 2
        cx, cy = (r.box_xyxy[0] + r.box_xyxy[2]) / 2, (r.box_xyxy[1] + r.box_xyxy[3]) / 2
        assert tag_box[0] < cx < tag_box[2] and tag_box[1] < cy < tag_box[3]
    assert seen_two >= 20  # the test is meaningful: the detector did see the second person


def _two_faces(face: np.ndarray, left_scale: float, right_scale: float) -> np.ndarray:
    canvas = np.full((360, 640, 3), 200, np.uint8)
    for scale, x0 in ((left_scale, 10), (right_scale, 330)):
        s = int(290 * scale)
        canvas[20 : 20 + s, x0 : x0 + s] = cv2.resize(face, (s, s), interpolation=cv2.INTER_AREA)
    return canvas


def test_continuity_and_hysteresis_with_two_real_faces(astronaut: np.ndarray):
    face = astronaut[30:230, 125:325]  # the head
    stage = FaceStage(FaceStageConfig(detect_every_n_frames=1), device="cpu")
    r = stage.process(_two_faces(face, 1.0, 0.8))
    assert r.num_faces == 2 and (r.box_xyxy[0] + r.box_xyxy[2]) / 2 < 320  # the larger (left) face
    # the right face grows slightly larger: the driver stays left (continuity + hysteresis)
    for right in (0.9, 1.0, 1.05):
        r = stage.process(_two_faces(face, 1.0, right))
        assert r.num_faces == 2 and (r.box_xyxy[0] + r.box_xyxy[2]) / 2 < 320, right
    # a fresh stream picks the now larger right face
    stage.reset()
    r = stage.process(_two_faces(face, 0.8, 1.05))
    assert (r.box_xyxy[0] + r.box_xyxy[2]) / 2 > 320


def test_select_driver_hand_cases():
    cfg = FaceStageConfig()
    wh = (640, 480)
    big_corner = np.array([[0.0, 0.0, 200.0, 200.0]])
    small_centre = np.array([[290.0, 210.0, 350.0, 270.0]])
    boxes = np.concatenate([small_centre, big_corner])
    assert select_driver(boxes, wh, None, cfg) == 1  # size wins over centrality by default
    equal = np.array([[0.0, 0.0, 100.0, 100.0], [270.0, 190.0, 370.0, 290.0]])
    assert select_driver(equal, wh, None, cfg) == 1  # equal sizes: the central one
    # continuing driver (index 0) kept against a slightly better challenger, dropped against a much better one
    prev = np.array([0.0, 0.0, 100.0, 100.0])
    challenger = np.array([[0.0, 0.0, 100.0, 100.0], [270.0, 190.0, 380.0, 300.0]])
    assert select_driver(challenger, wh, prev, cfg) == 0
    assert select_driver(challenger, wh, prev, FaceStageConfig(weight_continuity=0.0, switch_margin=0.0)) == 1


@pytest.mark.parametrize(
    "frame",
    [
        np.zeros((480, 640, 3), np.uint8),
        np.full((480, 640, 3), 128, np.uint8),
        np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8),
        np.random.default_rng(2).integers(0, 256, (240, 320, 3), dtype=np.uint8),
    ],
    ids=["black", "grey", "noise640", "noise320"],
)
def test_no_face_on_faceless_frames(stage: FaceStage, frame: np.ndarray):
    stage.reset()
    for _ in range(3):
        r = stage.process(frame)
        assert not r.face_present and r.reason == "no face detected" and r.landmarks is None


def test_no_face_on_background_crop(stage: FaceStage):
    frames = read_frames(shared("videos", "000009M_FTN.avi"))
    stage.reset()
    for f in frames[90:100]:  # second person gone; the wall and window right of the driver
        r = stage.process(np.ascontiguousarray(f[:, 232:]))
        assert not r.face_present
    for f in read_frames(SAMPLES / "id2_vcd_swwp2s.mpg")[:5]:  # blue studio background left of the speaker
        r = stage.process(np.ascontiguousarray(f[:, :110]))
        assert not r.face_present


def test_face_lost_then_redetected(stage: FaceStage, astronaut: np.ndarray):
    stage.reset()
    assert stage.process(astronaut).face_present
    assert not stage.process(np.zeros_like(astronaut)).face_present  # tracking fails, detector finds nothing
    assert stage.tracking_roi is None
    r = stage.process(astronaut)
    assert r.face_present and r.detector_ran


@pytest.mark.parametrize(
    ("frame", "reason"),
    [
        (np.zeros((0, 0, 3), np.uint8), "empty"),
        (np.zeros((0, 640, 3), np.uint8), "empty"),
        (np.zeros((1, 1, 3), np.uint8), "smaller than"),
        (np.zeros((1, 1), np.uint8), "smaller than"),
        (np.zeros((48, 64, 2), np.uint8), "shape"),
        (np.zeros((2, 48, 64, 3), np.uint8), "shape"),
        (np.full((48, 64, 3), np.nan, np.float32), "non-finite"),
        (np.full((48, 64, 3), 300.0), "float values"),
        (np.zeros((48, 64, 3), np.int32), "dtype"),
        (np.zeros((48, 64, 3), bool), "dtype"),
    ],
)
def test_invalid_frames_give_no_face(stage: FaceStage, frame: np.ndarray, reason: str):
    r = stage.process(frame)
    assert not r.face_present and r.reason is not None
    assert r.reason.startswith("invalid frame") and reason in r.reason and "\n" not in r.reason


def test_non_array_raises_model_error(stage: FaceStage):
    with pytest.raises(ModelError, match="numpy array"):
        stage.process([[0, 0, 0]])  # type: ignore[arg-type]


def test_convertible_frames_find_the_face(stage: FaceStage, astronaut: np.ndarray):
    grey = cv2.cvtColor(astronaut, cv2.COLOR_BGR2GRAY)
    variants = {
        "grey2d": grey,
        "grey1ch": grey[:, :, None],
        "bgra": cv2.cvtColor(astronaut, cv2.COLOR_BGR2BGRA),
        "float01": astronaut.astype(np.float32) / 255.0,
        "float255": astronaut.astype(np.float64),
        "uint16": astronaut.astype(np.uint16) * 257,
        "strided": astronaut[:, ::-1],  # a negative-stride (mirrored) view
    }
    for name, frame in variants.items():
        stage.reset()
        r = stage.process(frame)
        assert r.face_present, name
    img, reason = prepare_frame(astronaut.astype(np.uint16) * 257)
    assert reason is None and np.array_equal(img, astronaut)


def test_4k_frame(stage: FaceStage, astronaut: np.ndarray):
    canvas = np.full((2160, 3840, 3), 90, np.uint8)
    canvas[:, 840:3000] = cv2.resize(astronaut, (2160, 2160), interpolation=cv2.INTER_CUBIC)
    stage.reset()
    r4k = [stage.process(canvas) for _ in range(3)][-1]  # detection, then two tracked frames
    stage.reset()
    r = [stage.process(astronaut) for _ in range(3)][-1]
    assert r4k.face_present and r.face_present
    # the same landmarks, scaled by 2160 / 512 and shifted by 840 px (median within 1.5 % of the face width;
    # the two detections differ a little because the face is 72 px vs 128 px wide in the detector input)
    expected = r.landmarks[:, :2] * (2160 / 512) + (840, 0)
    face_w = r4k.box_xyxy[2] - r4k.box_xyxy[0]
    assert np.median(np.abs(r4k.landmarks[:, :2] - expected)) < 0.015 * face_w


def test_config_validation():
    from dms.config import load_config

    cfg = load_config(overrides={"face": {"detect_every_n_frames": 5, "weight_size": 2}}).face
    assert cfg.weight_size == 2.0 and isinstance(cfg.weight_size, float) and cfg.detect_every_n_frames == 5
    with pytest.raises(DmsError, match="unknown key face.detect_every "):
        load_config(overrides={"face": {"detect_every": 5}})
    with pytest.raises(DmsError, match="face.detect_every_n_frames must be an integer"):
        load_config(overrides={"face": {"detect_every_n_frames": "5"}})
    with pytest.raises(DmsError, match="face.presence_threshold = 1.5 out of range"):
        FaceStageConfig(presence_threshold=1.5)
    with pytest.raises(DmsError, match="unknown key face.device"):  # the device is [pipeline]'s
        load_config(overrides={"face": {"device": "cpu"}})


def test_periodic_check_keeps_a_tracked_driver_the_detector_misses(astronaut: np.ndarray, monkeypatch):
    stage = FaceStage(FaceStageConfig(detect_every_n_frames=1), device="cpu")
    first = stage.process(astronaut)
    assert first.face_present and first.detector_ran
    monkeypatch.setattr(stage.pipeline, "detect", lambda frame: [])
    r = stage.process(astronaut)  # second frame: periodic detection, which now finds nothing
    assert r.face_present and r.detector_ran and r.num_faces == 1 and r.detector_score is None
    assert np.abs(r.landmarks - first.landmarks).max() < 6.0


def test_cuda_request_without_cuda_is_a_one_line_model_error():
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA present: nothing to reject")
    with pytest.raises(ModelError, match="CUDA is not available"):
        FaceStage(FaceStageConfig(), device="cuda")


def test_absurd_tracked_landmarks_drop_the_track_and_the_detector_runs(astronaut: np.ndarray, monkeypatch):
    """Landmarks a broken network might give (1e9 px: a ROI thousands of frames wide) are not tracked: the next
    frame runs the detector on the real face (OpenCV's warp would overflow on such a ROI and crash the process)."""
    stage = FaceStage(FaceStageConfig(), device="cpu")
    good = stage.pipeline.landmarks
    huge = stage.process(astronaut).landmarks * 1e9
    stage.reset()
    monkeypatch.setattr(stage.pipeline, "landmarks", lambda frame, roi: MeshResult(huge, 1.0, roi))
    assert stage.process(astronaut).face_present  # accepted once (presence 1), its ROI is not tracked
    assert stage.tracking_roi is None
    monkeypatch.setattr(stage.pipeline, "landmarks", good)
    r = stage.process(astronaut)
    assert r.face_present and r.detector_ran


@pytest.mark.parametrize("scale", [1e8, 1e30, float("inf"), float("nan")])
def test_cv2_crops_refuse_maps_beyond_the_coordinate_limit(astronaut: np.ndarray, scale: float):
    """cv2.warpAffine crashes the process on maps of ~1e8 px per output pixel (measured, OpenCV 5.1): the crop
    functions refuse them with one ModelError instead; a ROI just inside the limit still crops."""
    from models import roi as roi_mod

    far = roi_mod.Roi(0.0, 0.0, scale, 0.0)
    for crop in (roi_mod.crop, roi_mod.crop_mediapipe):
        with pytest.raises(ModelError, match="cannot crop"):
            crop(astronaut, far)
    edge = roi_mod.MAX_CROP_COORD_PX
    assert roi_mod.crop_mediapipe(astronaut, roi_mod.Roi(0.0, 0.0, edge, 0.0)).shape == (192, 192, 3)
    with pytest.raises(ModelError):
        roi_mod.crop_mediapipe(astronaut, roi_mod.Roi(0.0, 0.0, 2.01 * edge, 0.0))
