"""Batched face stage for recorded files: every network (the attention mesh included) computes each sample as in
a batch of one (bit for bit, native kernels on and off), the batched per_frame step gives FaceStage's results
with either landmark model, and a batched pipeline run writes the same frames.csv rows and events as a
frame-by-frame run."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dms.batch.face_batch import BatchedFaceStage
from dms.config import DmsConfig, load_config
from dms.errors import DmsError
from dms.face import FaceStage, FaceStageConfig
from dms.pipeline import DmsPipeline
from dms.session import SessionOptions, SourceSpec, run_session
from models import native
from models.batch import run_net
from models.layers import Pointwise, per_sample_gemm, sample_accumulate, sample_product
from models.loading import load_model
from models.pipeline import FacePipeline
from models.types import FrameResult
from tests.data_paths import SAMPLES, SHARED_DATA, read_frames

CLIP = SAMPLES / "bbaf2n.mpg"  # 75 frames, one frontal face (shipped)
ZJU_CLIP = SHARED_DATA / "videos" / "000003M_FNN.avi"  # blinks (events); research-only, may be absent
NETS = {"blazeface_short": 128, "facemesh": 192, "iris_landmark": 64, "attention_mesh": 192}
# columns that time the run rather than describe the frame
TIMING_COLUMNS = {"wall_time_s", "decode_ms", "face_ms", "features_ms", "estimate_ms", "latency_ms"}


def _need_data(clip: Path = CLIP) -> None:
    if not clip.exists():
        pytest.skip(f"needs {clip.name} from the research-only data set (not in the repository): {clip.parent}")


@pytest.fixture(autouse=True)
def _one_thread() -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# ------------------------------------------------------------------------------------------ layers


def test_per_sample_rule() -> None:
    assert per_sample_gemm(9, 32) and per_sample_gemm(4, 128) and per_sample_gemm(1, 1404)
    assert per_sample_gemm(256, 2) and per_sample_gemm(64, 6)  # narrow outputs
    assert not per_sample_gemm(256, 32) and not per_sample_gemm(36, 128)
    assert not per_sample_gemm(None, 1)  # positions unknown: the plain product


def test_sample_product_and_accumulate_are_the_matrix_product() -> None:
    torch.manual_seed(0)
    rows, w = torch.randn(5 * 9, 16), torch.randn(16, 7)
    np.testing.assert_allclose(sample_product(rows, w, 9).numpy(), (rows @ w).numpy(), rtol=1e-5, atol=1e-5)
    acc = torch.randn(5 * 9, 7)
    expected = (acc + rows @ w).numpy()
    out = sample_accumulate(acc, rows, w, 9)
    assert out.data_ptr() == acc.data_ptr()  # in place
    np.testing.assert_allclose(out.numpy(), expected, rtol=1e-5, atol=1e-5)
    pw = Pointwise(16, 7, positions=9).requires_grad_(False)
    pw.bias.uniform_(-1, 1)
    assert pw.per_sample
    ref = rows @ pw.weight.reshape(7, 16).t() + pw.bias
    np.testing.assert_allclose(pw.rows(rows).numpy(), ref.numpy(), rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------------------------ networks


@pytest.mark.parametrize("use_native", [True, False], ids=["native", "torch-ops"])
@pytest.mark.parametrize("key", sorted(NETS))
def test_network_computes_each_sample_as_alone(key: str, use_native: bool) -> None:
    model = load_model(key, "cpu")
    if use_native and not native.enable(model).available:
        pytest.skip("native kernels unavailable on this machine")
    size = NETS[key]
    rng = np.random.default_rng(3)
    x = rng.uniform(0, 1, (9, size, size, 3)).astype(np.float32)
    alone = [run_net(model, x[i : i + 1], torch.device("cpu")) for i in range(len(x))]
    for n in (2, 3, 9):
        batched = run_net(model, x[:n], torch.device("cpu"))
        for k, out in enumerate(batched):
            expected = np.concatenate([a[k] for a in alone[:n]])
            assert out.shape == expected.shape
            assert np.array_equal(out, expected), (key, n, k, float(np.abs(out - expected).max()))
    # and the batch does not change what the input alone gives (no sample leaks into another)
    x2 = x.copy()
    x2[1] = 0.0
    assert np.array_equal(run_net(model, x2[:3], torch.device("cpu"))[0][0], alone[0][0][0])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("key", sorted(NETS))
def test_network_batch_on_cuda_matches_single_calls(key: str) -> None:
    model = load_model(key, "cuda")
    size = NETS[key]
    x = np.random.default_rng(4).uniform(0, 1, (8, size, size, 3)).astype(np.float32)
    device = torch.device("cuda")
    batched = run_net(model, x, device)
    for i in range(len(x)):
        for k, out in enumerate(run_net(model, x[i : i + 1], device)):
            np.testing.assert_allclose(batched[k][i : i + 1], out, rtol=1e-4, atol=1e-3)


def test_run_net_rejects_a_non_batch() -> None:
    model = load_model("iris_landmark", "cpu")
    with pytest.raises(ValueError, match="non-empty"):
        run_net(model, np.zeros((0, 64, 64, 3), np.float32), torch.device("cpu"))
    with pytest.raises(ValueError, match="non-empty"):
        run_net(model, np.zeros((64, 64, 3), np.float32), torch.device("cpu"))


# ------------------------------------------------------------------------------------------ face stage


@pytest.fixture(scope="module")
def stage() -> FaceStage:
    return FaceStage(FaceStageConfig(landmark_model="facemesh"), device="cpu")


def _same(a: FrameResult, b: FrameResult) -> bool:
    scalars = ("face_present", "num_faces", "detector_score", "presence_score", "detector_ran", "reason")
    if any(getattr(a, s) != getattr(b, s) for s in scalars):
        return False
    for name in ("box_xyxy", "landmarks", "iris_px"):
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
            return False
    return True


def _frames_with_edge_cases() -> list[np.ndarray]:
    _need_data()
    frames = read_frames(CLIP, 13)
    black = np.zeros_like(frames[0])  # no face: "no face detected"
    return [*frames[:5], black, np.zeros((4, 4, 3), np.uint8), frames[5].astype(np.float32) / 255.0, *frames[6:]]


@pytest.mark.parametrize(
    ("model", "refine_eyes"),
    [("facemesh", True), ("facemesh", False), ("attention", True)],
    ids=["facemesh-refined", "facemesh-mesh-only", "attention"],
)
def test_batched_step_equals_per_frame_face_stage(model: str, refine_eyes: bool) -> None:
    frames = _frames_with_edge_cases()
    stage = FaceStage(FaceStageConfig(landmark_model=model, refine_eyes=refine_eyes), device="cpu")
    expected = []
    for f in frames:
        stage.reset()
        expected.append(stage.process(f))
    assert [r.face_present for r in expected].count(False) == 2  # the black frame and the 4x4 one
    assert expected[5].reason == "no face detected" and str(expected[6].reason).startswith("invalid frame")
    assert (expected[0].iris_px is not None) == refine_eyes
    assert len(expected[0].landmarks) == (478 if refine_eyes else 468)
    batched = BatchedFaceStage(stage)
    for size in (1, 4, len(frames)):
        got = [r for i in range(0, len(frames), size) for r in batched.process_batch(frames[i : i + size])]
        assert len(got) == len(expected)
        assert all(_same(a, b) for a, b in zip(expected, got, strict=True)), size


def test_batched_step_rejects_a_non_array(stage: FaceStage) -> None:
    from models.errors import ModelError

    with pytest.raises(ModelError, match="numpy array"):
        BatchedFaceStage(stage).process_batch([np.zeros((32, 32, 3), np.uint8), "frame"])  # type: ignore[list-item]


class _CountingBackend:
    """A deterministic fake network pair (outputs from the input's mean) that counts its calls."""

    def __init__(self, batched: bool) -> None:
        self.calls = 0
        if batched:
            self.detector_batch = self._detector_batch
            self.mesh_batch = self._mesh_batch

    def detector(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        reg, logits = self._outputs(x)
        return reg[0], logits[0]

    def mesh(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        self.calls += 1
        return np.full((468, 3), float(x.mean())), float(x.mean())

    def _outputs(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = x.mean(axis=(1, 2, 3))
        reg = np.zeros((len(x), 896, 16), np.float32)
        reg[:, :, 2:4] = 40.0
        logits = np.tile(np.linspace(-5, 5, 896, dtype=np.float32), (len(x), 1)) + m[:, None].astype(np.float32)
        return reg, logits

    def _detector_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        return self._outputs(x)

    def _mesh_batch(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.calls += 1
        m = x.mean(axis=(1, 2, 3))
        return np.repeat(m[:, None, None], 468, axis=1).repeat(3, axis=2), m


def test_pipeline_batches_only_with_a_batching_backend() -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(5)]
    plain, batching = _CountingBackend(False), _CountingBackend(True)
    a, b = FacePipeline(plain), FacePipeline(batching)  # type: ignore[arg-type]
    dets_a, dets_b = a.detect_batch(frames), b.detect_batch(frames)
    assert (plain.calls, batching.calls) == (5, 1)
    assert [[d.score for d in ds] for ds in dets_a] == [[d.score for d in ds] for ds in dets_b]
    assert all(ds for ds in dets_a)
    from models.roi import Roi

    rois = [Roi(32.0, 24.0, 40.0, 0.1 * i) for i in range(5)]
    mesh_a, mesh_b = a.landmarks_batch(frames, rois), b.landmarks_batch(frames, rois)
    assert (plain.calls, batching.calls) == (10, 2)
    for x, y in zip(mesh_a, mesh_b, strict=True):
        assert x.presence == y.presence and np.array_equal(x.landmarks, y.landmarks)


# ------------------------------------------------------------------------------------------ pipeline


def _config(batch_frames: int) -> DmsConfig:
    """per_frame mode with FaceMesh + iris: the configuration that batches."""
    return load_config(
        overrides=[
            f"pipeline.batch_frames={batch_frames}",
            'pipeline.face_mode="per_frame"',
            'face.landmark_model="facemesh"',
        ]
    )


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def shared_stage() -> FaceStage:
    return FaceStage(_config(1).face, device="cpu")


def _run(clip: Path, out: Path, batch_frames: int, stage: FaceStage, **kw: Any) -> dict[str, Any]:
    cfg = _config(batch_frames)
    pipe = DmsPipeline(cfg, device="cpu", face_stage=stage)
    summary = run_session(
        SourceSpec(path=clip), cfg, SessionOptions(out_dir=out, progress=False, **kw), pipeline=pipe
    ).summary
    assert summary is not None
    return summary


@pytest.mark.parametrize("clip", [CLIP, ZJU_CLIP], ids=lambda p: p.stem)
def test_batched_run_writes_the_frame_by_frame_rows_and_events(
    clip: Path, shared_stage: FaceStage, tmp_path: Path
) -> None:
    _need_data(clip)
    one = _run(clip, tmp_path / "one", 1, shared_stage, max_frames=None if clip == CLIP else 200)
    eight = _run(clip, tmp_path / "eight", 8, shared_stage, max_frames=None if clip == CLIP else 200)
    assert (one["face_batch_frames"], eight["face_batch_frames"]) == (1, 8)
    rows_one, rows_eight = _rows(tmp_path / "one" / "frames.csv"), _rows(tmp_path / "eight" / "frames.csv")
    assert len(rows_one) == one["frames_processed"] > 70
    assert rows_eight == rows_one
    assert sum(r["face_present"] == "1" for r in rows_one) > 0.9 * len(rows_one)
    events_one = json.loads((tmp_path / "one" / "events.json").read_text())
    events_eight = json.loads((tmp_path / "eight" / "events.json").read_text())
    assert events_eight == events_one
    if clip == ZJU_CLIP:
        assert any(e["kind"] == "blink" for e in events_one)


def test_batched_run_stops_on_the_frame_it_was_asked_to(shared_stage: FaceStage, tmp_path: Path) -> None:
    _need_data()
    summary = _run(CLIP, tmp_path, 8, shared_stage, max_frames=5)
    assert summary["complete"] is False and summary["frames_processed"] == 5
    assert [r["frame_index"] for r in _rows(tmp_path / "frames.csv")] == ["0", "1", "2", "3", "4"]


def test_live_and_tracking_runs_are_not_batched(shared_stage: FaceStage, tmp_path: Path) -> None:
    _need_data()
    live = _run(CLIP, tmp_path / "live", 8, shared_stage, live=True, max_frames=3)
    assert live["face_batch_frames"] == 1
    cfg = _config(8)
    cfg = dataclasses.replace(cfg, pipeline=dataclasses.replace(cfg.pipeline, face_mode="tracking"))
    assert DmsPipeline(cfg, device="cpu", face_stage=shared_stage).batched_face is None


def test_batch_frames_config() -> None:
    assert load_config(None).pipeline.batch_frames == 16
    assert load_config(overrides={"pipeline": {"batch_frames": 32}}).pipeline.batch_frames == 32
    for bad in (0, 257):
        with pytest.raises(DmsError, match="batch_frames"):
            load_config(overrides={"pipeline": {"batch_frames": bad}})
    with pytest.raises(DmsError, match="integer"):
        load_config(overrides={"pipeline": {"batch_frames": 2.5}})


def test_attention_mesh_batches_in_per_frame_mode(tmp_path: Path) -> None:
    """The default landmark model (the attention mesh) batches in per_frame mode, with the frame-by-frame rows and
    events; tracking (the default face mode) never batches a file."""
    _need_data()
    cfg = load_config(overrides=['pipeline.face_mode="per_frame"', "pipeline.batch_frames=8"])
    assert cfg.face.landmark_model == "attention"
    stage = FaceStage(cfg.face, device="cpu")
    assert DmsPipeline(cfg, device="cpu", face_stage=stage).batched_face is not None
    one_cfg = load_config(overrides=['pipeline.face_mode="per_frame"', "pipeline.batch_frames=1"])
    one = _run_cfg(one_cfg, CLIP, tmp_path / "one", stage)
    eight = _run_cfg(cfg, CLIP, tmp_path / "eight", stage)
    assert (one["face_batch_frames"], eight["face_batch_frames"]) == (1, 8)
    rows_one, rows_eight = _rows(tmp_path / "one" / "frames.csv"), _rows(tmp_path / "eight" / "frames.csv")
    assert len(rows_one) == one["frames_processed"] == 75 and rows_eight == rows_one
    assert sum(r["face_present"] == "1" for r in rows_one) > 70
    assert json.loads((tmp_path / "eight" / "events.json").read_text()) == json.loads(
        (tmp_path / "one" / "events.json").read_text()
    )
    tracking = load_config(overrides=["pipeline.batch_frames=8"])
    assert tracking.pipeline.face_mode == "tracking"
    assert DmsPipeline(tracking, device="cpu", face_stage=stage).batched_face is None


def _run_cfg(cfg: DmsConfig, clip: Path, out: Path, stage: FaceStage, **kw: Any) -> dict[str, Any]:
    pipe = DmsPipeline(cfg, device="cpu", face_stage=stage)
    summary = run_session(
        SourceSpec(path=clip), cfg, SessionOptions(out_dir=out, progress=False, **kw), pipeline=pipe
    ).summary
    assert summary is not None
    return summary
