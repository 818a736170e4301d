"""The face stage and the pipeline on CUDA, where a GPU exists (skipped otherwise): the same landmarks as on the
CPU (float rounding only), devices chosen as asked, and ``--jobs`` spreading workers over the visible GPUs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from dms.batch.job import BatchJob
from dms.batch.run import _spread_devices
from dms.config import load_config
from dms.face import FaceStage, FaceStageConfig
from models.device import select_device
from models.errors import ModelError
from tests.data_paths import SAMPLES, TEST_DATA

needs_cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (none visible)")


def test_cuda_request_without_gpu_is_one_line() -> None:
    if torch.cuda.is_available():
        pytest.skip("a GPU is visible")
    with pytest.raises(ModelError, match="CUDA is not available"):
        select_device("cuda:0")
    assert select_device("auto").type == "cpu"


def test_jobs_spread_over_gpus(monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = load_config(None)
    jobs = [BatchJob(f"v{i}.mp4", f"out/v{i}", cfg, "cuda") for i in range(5)]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert [j.device for j in _spread_devices(jobs, "cuda", 2)] == ["cuda:0", "cuda:1", "cuda:0", "cuda:1", "cuda:0"]
    assert [j.device for j in _spread_devices(jobs, "cuda", 1)] == ["cuda"] * 5  # one worker: as asked
    assert [j.device for j in _spread_devices(jobs, "cpu", 2)] == ["cuda"] * 5  # not a GPU request: untouched
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    assert [j.device for j in _spread_devices(jobs, "cuda", 2)] == ["cuda"] * 5  # one GPU: nothing to spread


@needs_cuda
@pytest.mark.parametrize("device", ["cuda", "cuda:0"])
def test_face_stage_on_cuda_matches_cpu(device: str) -> None:
    frames = [cv2.imread(str(TEST_DATA / "astronaut.png"))]
    cap = cv2.VideoCapture(str(SAMPLES / "bbaf2n.mpg"))
    for _ in range(10):
        ok, f = cap.read()
        assert ok
        frames.append(f)
    cap.release()
    cpu, gpu = FaceStage(FaceStageConfig(), device="cpu"), FaceStage(FaceStageConfig(), device=device)
    for frame in frames:
        a, b = cpu.process(frame), gpu.process(frame)
        assert a.face_present and b.face_present
        assert a.landmarks is not None and b.landmarks is not None
        assert float(np.abs(a.landmarks - b.landmarks).max()) < 0.05  # px: float rounding, not a different answer
