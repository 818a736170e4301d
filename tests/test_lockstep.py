"""Lockstep (dms/batch/lockstep.py): network calls of several threads merged into batches only when every live thread
waits, each thread getting its own outputs; videos tracked side by side give exactly the results of running each
alone (FrameResults, and frames.csv rows and events of a folder run)."""

from __future__ import annotations

import csv
import json
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from dms.batch.lockstep import DETECTOR, MESH, Lockstep, LockstepAttention, LockstepBackend, lockstep_networks
from dms.batch.run import lockstep_capable, lockstep_groups, plan_jobs, run_batch, run_job, run_lockstep_jobs
from dms.config import load_config
from dms.face import FaceStage, FaceStageConfig
from models.attention import AttentionPipeline
from models.pipeline import BatchInferenceBackend
from models.types import FrameResult
from tests.data_paths import SAMPLES, read_frames

CLIPS = ["bbaf2n.mpg", "grid_joined_covered.mp4", "id2_vcd_swwp2s.mpg"]  # shipped; the second hides the face
TIMING_COLUMNS = {"wall_time_s", "decode_ms", "face_ms", "features_ms", "estimate_ms", "latency_ms"}


@pytest.fixture(autouse=True)
def _one_thread() -> Any:
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _double(x: np.ndarray) -> tuple[np.ndarray, ...]:
    return (2.0 * x, x.sum(axis=(1, 2, 3)))


def _threads(n: int, target: Any) -> None:
    """Run target(i) for i < n in threads with this thread's torch thread count (as dms.batch.run does: OpenMP's
    count is per thread)."""
    per_op = torch.get_num_threads()

    def run(i: int) -> None:
        torch.set_num_threads(per_op)
        target(i)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not any(t.is_alive() for t in threads), "lockstep deadlocked"


def test_calls_are_batched_only_when_every_live_participant_waits() -> None:
    calls = {0: 3, 1: 5, 2: 1}  # participant -> how many calls before it leaves
    lock = Lockstep(3, {"net": _double})
    got: dict[int, list[tuple[np.ndarray, ...]]] = {i: [] for i in calls}

    def work(i: int) -> None:
        try:
            for k in range(calls[i]):
                got[i].append(lock.call("net", np.full((1, 2, 2, 1), 10.0 * i + k)))
        finally:
            lock.leave()

    _threads(3, work)
    # three in the first batch, two while participant 2 is gone, then participant 1 alone
    assert lock.batches["net"] == [3, 2, 2, 1, 1]
    for i, outs in got.items():
        for k, (doubled, total) in enumerate(outs):  # each caller gets its own sample's outputs
            assert doubled.shape == (1, 2, 2, 1) and float(doubled.max()) == 2.0 * (10.0 * i + k)
            assert total.shape == (1,) and float(total[0]) == 4.0 * (10.0 * i + k)


def test_each_network_runs_its_own_batch_and_errors_reach_every_caller() -> None:
    def broken(x: np.ndarray) -> tuple[np.ndarray, ...]:
        raise ValueError("net failed")

    lock = Lockstep(2, {"a": _double, "b": broken})
    results: dict[int, Any] = {}

    def work(i: int) -> None:
        try:
            results[i] = lock.call("a" if i == 0 else "b", np.ones((1, 1, 1, 1)))
        except ValueError as exc:
            results[i] = str(exc)
        finally:
            lock.leave()

    _threads(2, work)
    assert lock.batches == {"a": [1], "b": [1]}
    assert float(results[0][0][0, 0, 0, 0]) == 2.0 and results[1] == "net failed"


def test_bad_calls_are_refused() -> None:
    lock = Lockstep(1, {"net": _double})
    with pytest.raises(ValueError, match="one sample"):
        lock.call("net", np.zeros((2, 1, 1, 1)))
    with pytest.raises(KeyError, match="unknown network"):
        lock.call("other", np.zeros((1, 1, 1, 1)))
    lock.leave()
    with pytest.raises(RuntimeError, match="every participant left"):
        lock.call("net", np.zeros((1, 1, 1, 1)))
    with pytest.raises(ValueError, match="at least one"):
        Lockstep(0, {})


def _same(a: FrameResult, b: FrameResult) -> bool:
    scalars = ("face_present", "num_faces", "detector_score", "presence_score", "detector_ran", "reason")
    if any(getattr(a, s) != getattr(b, s) for s in scalars):
        return False
    for name in ("box_xyxy", "landmarks", "iris_px"):
        x, y = getattr(a, name), getattr(b, name)
        if (x is None) != (y is None) or (x is not None and not np.array_equal(x, y)):
            return False
    return True


def test_videos_tracked_side_by_side_get_their_results_alone() -> None:
    videos = [read_frames(SAMPLES / c, n) for c, n in zip(CLIPS, (40, 265, 60), strict=True)]
    alone = FaceStage(FaceStageConfig(detect_every_n_frames=10), device="cpu")
    expected = []
    for frames in videos:
        alone.reset()
        expected.append([alone.process(f) for f in frames])
    assert any(not r.face_present for r in expected[1])  # the covered clip loses the face (detector reruns)
    backend, pipeline = alone.backend, alone.pipeline
    assert isinstance(backend, BatchInferenceBackend) and isinstance(pipeline, AttentionPipeline)
    lock = Lockstep(len(videos), lockstep_networks(backend, pipeline.attention))
    got: dict[int, list[FrameResult]] = {}

    def work(i: int) -> None:
        stage = FaceStage(
            alone.config,
            backend=LockstepBackend(lock, backend),
            attention_backend=LockstepAttention(lock),
            input_crops=pipeline.input_crops,
        )
        try:
            got[i] = [stage.process(f) for f in videos[i]]
        finally:
            lock.leave()

    _threads(len(videos), work)
    for i, frames in enumerate(videos):
        assert len(got[i]) == len(frames)
        assert all(_same(a, b) for a, b in zip(expected[i], got[i], strict=True)), CLIPS[i]
    assert max(lock.batches[MESH]) == 3 and max(lock.batches[DETECTOR]) >= 2  # batched across the videos


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(fh)]


def test_folder_videos_in_lockstep_write_what_each_writes_alone(tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    folder.mkdir()
    for c in CLIPS:
        (folder / c).symlink_to(SAMPLES / c)
    cfg = load_config(overrides=["pipeline.batch_videos=3"])
    assert lockstep_capable(cfg) and not lockstep_capable(load_config(overrides=["pipeline.batch_videos=1"]))
    assert not lockstep_capable(load_config(overrides=['pipeline.face_mode="per_frame"']))
    one = plan_jobs(folder, tmp_path / "alone", cfg, "cpu")
    side = plan_jobs(folder, tmp_path / "lockstep", cfg, "cpu")
    rows_alone = [run_job(j) for j in one]
    rows_side = run_lockstep_jobs(side)
    for a, b in zip(rows_alone, rows_side, strict=True):
        assert a["status"] == b["status"] == "ok" and a["frames_processed"] == b["frames_processed"] > 70
        out_a, out_b = Path(a["out_dir"]), Path(b["out_dir"])
        assert _rows(out_b / "frames.csv") == _rows(out_a / "frames.csv")
        assert json.loads((out_b / "events.json").read_text()) == json.loads((out_a / "events.json").read_text())
        summary_a, summary_b = (json.loads((o / "summary.json").read_text()) for o in (out_a, out_b))
        assert (summary_a["face_batch_videos"], summary_b["face_batch_videos"]) == (1, 3)


def test_folder_run_side_by_side_equals_one_video_after_another(tmp_path: Path) -> None:
    """``hmvfas dms FOLDER`` with ``batch_videos = 8`` (lockstep in a spawned worker) against the default, one
    video after another (``batch_videos = 1``)."""
    folder = tmp_path / "videos"
    folder.mkdir()
    for c in CLIPS:
        (folder / c).symlink_to(SAMPLES / c)
    side_cfg = load_config(overrides=["pipeline.batch_videos=8"])
    assert lockstep_capable(side_cfg) and not lockstep_capable(load_config(None))  # the default: one by one
    side = run_batch(folder, tmp_path / "default", side_cfg, jobs=1, device="cpu", progress=False)
    alone = run_batch(
        folder,
        tmp_path / "alone",
        load_config(None),
        jobs=1,
        device="cpu",
        progress=False,
    )
    by_video = {r["video"]: r for r in alone["rows"]}
    assert len(side["rows"]) == len(by_video) == 3
    for row in side["rows"]:
        other = by_video[row["video"]]
        assert row["status"] == other["status"] == "ok"
        out_a, out_b = Path(other["out_dir"]), Path(row["out_dir"])
        assert _rows(out_b / "frames.csv") == _rows(out_a / "frames.csv")
        assert json.loads((out_b / "events.json").read_text()) == json.loads((out_a / "events.json").read_text())
        assert json.loads((out_b / "summary.json").read_text())["face_batch_videos"] == 3


def test_groups_fill_every_worker_and_keep_devices_apart(tmp_path: Path) -> None:
    cfg = load_config(None)
    jobs = plan_jobs(SAMPLES, tmp_path, cfg, "cpu") * 4  # 12 videos
    assert [len(g) for g in lockstep_groups(jobs, 1, 8)] == [8, 4]
    assert [len(g) for g in lockstep_groups(jobs, 2, 8)] == [6, 6]
    assert [len(g) for g in lockstep_groups(jobs, 4, 8)] == [3, 3, 3, 3]
    assert [len(g) for g in lockstep_groups(jobs, 1, 1)] == [1] * 12
    import dataclasses

    mixed = [dataclasses.replace(j, device=f"cuda:{i % 2}") for i, j in enumerate(jobs[:4])]
    assert [[j.device for j in g] for g in lockstep_groups(mixed, 1, 8)] == [["cuda:0"], ["cuda:1"]] * 2
