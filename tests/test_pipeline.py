"""Pipeline: records, configuration, atomic outputs, the generator API, and recorded vs live agreement."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
import tomllib
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dms.config import DmsConfig, config_to_toml, load_config
from dms.errors import DmsError
from dms.outputs import RunWriter, percentiles, read_frames_csv
from dms.pipeline import DmsPipeline, iter_pipeline, iter_records
from dms.records import COLUMNS, PER_FRAME_COLUMNS, FrameRecord
from dms.session import SessionOptions, SourceSpec, StopFlag, run_session
from dms.state.temporal import DriverEvent
from tests.data_paths import SAMPLES, TEST_DATA

VIDEOS = SAMPLES
CLIP = VIDEOS / "bbaf2n.mpg"  # frontal GRID speaker, 75 frames at 25 fps



def _run(
    source: SourceSpec,
    out: Path,
    cfg: DmsConfig,
    pipeline: DmsPipeline | None = None,
    stop: StopFlag | None = None,
    capture_factory: Any = None,
    **options: Any,
) -> dict[str, Any]:
    """The summary.json of one run session into ``out`` (``options``: SessionOptions fields)."""
    opts = SessionOptions(out_dir=out, **options)
    summary = run_session(source, cfg, opts, pipeline=pipeline, stop=stop, capture_factory=capture_factory).summary
    assert summary is not None
    return summary


def _record(**over: Any) -> FrameRecord:
    base: dict[str, Any] = {name: None for name in COLUMNS}
    base.update(
        frame_index=3,
        timestamp_s=0.12,
        wall_time_s=1.7e9,
        face_present=True,
        num_faces=1,
        eye_closed=False,
        blink_active=True,
        yawn_active=False,
        long_closure_active=False,
        looking_away=False,
        calibrated=True,
        reaction_confidence=0.7,
        decode_ms=1.0,
        face_ms=10.0,
        features_ms=0.5,
        estimate_ms=0.25,
        latency_ms=12.0,
        efv=0.3,
        perclos=0.05,
        reaction_time_s=1.25,
    )
    base.update(over)
    return FrameRecord(**base)


# ------------------------------------------------------------------------------------------ records


def test_record_row_round_trip_and_units_in_names() -> None:
    r = _record(mfv=None, unknown_reason=None)
    row = r.to_row()
    assert list(row) == list(COLUMNS)
    assert row["mfv"] == "" and row["blink_active"] == "1" and row["eye_closed"] == "0"
    assert row["timestamp_s"] == "0.12"  # repr: the shortest text that reads back as the same float
    back = FrameRecord.from_row(row)
    assert back == r
    for name in COLUMNS:
        assert name == name.lower() and " " not in name


def test_record_to_driver_state() -> None:
    s = _record().to_driver_state()
    assert s.sequence == 3 and s.source_timestamp_s == 0.12 and s.reaction_time_s == 1.25
    assert s.features == {"efv": 0.3, "perclos": 0.05}  # None features are left out
    unknown = _record(
        reaction_time_s=None,
        reaction_confidence=0.0,
        unknown_reason="no_face",
        unknown_detail="no face",
        face_present=False,
    )
    st = unknown.to_driver_state()
    assert st.reaction_time_s is None and st.unknown_reason == "no_face" and not st.face_present


def test_nonfinite_float_written_as_empty_cell() -> None:
    assert _record(h_f=math.nan).to_row()["h_f"] == ""


# ------------------------------------------------------------------------------------------ config


def test_default_config_loads_and_round_trips_through_toml() -> None:
    cfg = load_config(None)
    assert cfg == DmsConfig()  # the defaults live in the dataclasses only
    text = config_to_toml(cfg)
    assert load_config(overrides=tomllib.loads(text)) == cfg
    assert "checkpoint_s = 2.0" in text and "[s]" in text.split("checkpoint_s = 2.0", 1)[1].splitlines()[0]
    assert "device" not in tomllib.loads(text)["face"]  # the device and threads are [pipeline]'s


def test_user_config_overrides_and_rejects_unknown_keys(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text(
        "[source]\nimage_fps = 12\n[temporal]\nlong_closure_s = 0.7\n[face]\ndetect_every_n_frames = 5\n"
    )
    cfg = load_config(p)
    assert cfg.source.image_fps == 12.0 and isinstance(cfg.source.image_fps, float)
    assert cfg.temporal.long_closure_s == 0.7 and cfg.face.detect_every_n_frames == 5
    bad = {
        "[source]\nimage_fsp = 1\n": "unknown key",
        "[sources]\nimage_fps = 1\n": "unknown table",
        "[pipeline]\ndevice = 'tpu'\n": "device",
        "[source]\nqueue_size = 'four'\n": "integer",
        "[pipeline]\ncheckpoint_s = true\n": "number",
        "[source\n": "invalid TOML",
    }
    for text, match in bad.items():
        p.write_text(text)
        with pytest.raises(DmsError, match=match):
            load_config(p)
    with pytest.raises(DmsError, match="not found"):
        load_config(tmp_path / "missing.toml")


# ------------------------------------------------------------------------------------------ outputs


def test_writer_checkpoints_are_complete_files_and_exception_marks_incomplete(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with pytest.raises(RuntimeError), RunWriter(out, info={"source": "x"}, checkpoint_s=1e9) as w:
        for i in range(5):
            w.write(_record(frame_index=i, timestamp_s=i / 25, latency_ms=float(i)))
        w.checkpoint(complete=False)
        assert len(read_frames_csv(out / "frames.csv")) == 5
        for i in range(5, 8):
            w.write(_record(frame_index=i, timestamp_s=i / 25, latency_ms=float(i)))
        # not yet checkpointed: the visible file still holds the previous complete version
        assert len(read_frames_csv(out / "frames.csv")) == 5
        w.add_events([DriverEvent("blink", onset_s=0.1, offset_s=0.2, duration_s=0.1)])
        raise RuntimeError("boom")
    rows = read_frames_csv(out / "frames.csv")
    assert [r.frame_index for r in rows] == list(range(8))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["stopped_by"] == "RuntimeError"
    assert summary["frames_processed"] == 8 and summary["source"] == "x"
    assert summary["event_counts"] == {"blink": 1}
    assert summary["latency_ms"]["p50"] == pytest.approx(np.percentile(np.arange(8.0), 50))
    assert json.loads((out / "events.json").read_text())[0]["kind"] == "blink"
    assert not any(p.name.startswith(".") for p in out.iterdir())  # no temp or work files left


def test_percentiles_match_numpy() -> None:
    x = np.random.default_rng(1).exponential(10.0, 1000)
    p = percentiles(x)
    assert p["p99"] == pytest.approx(np.percentile(x, 99)) and p["max"] == pytest.approx(x.max())
    assert percentiles([])["p50"] is None


# ------------------------------------------------------------------------------------------ pipeline


@pytest.fixture(scope="module")
def pipeline_cfg() -> DmsConfig:
    """The defaults in per_frame face mode (the mode in which live and recorded runs agree frame by frame)."""
    cfg = load_config(None)
    return dataclasses.replace(cfg, pipeline=dataclasses.replace(cfg.pipeline, face_mode="per_frame"))


@pytest.fixture(scope="module")
def recorded(
    pipeline_cfg: DmsConfig, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("recorded")
    summary = _run(SourceSpec(path=CLIP), out, pipeline_cfg, progress=False)
    return out, summary


def test_recorded_run_outputs(recorded: tuple[Path, dict[str, Any]]) -> None:
    out, summary = recorded
    rows = read_frames_csv(out / "frames.csv")
    assert [r.frame_index for r in rows] == list(range(75))
    np.testing.assert_allclose([r.timestamp_s for r in rows], np.arange(75) / 25.0, atol=1e-6)
    assert summary["complete"] is True and summary["frames_processed"] == 75
    assert summary["dropped_frames"] == 0 and summary["frames_decoded"] == 75
    # a frontal, well-lit face in every frame of this GRID clip
    assert all(r.face_present for r in rows)
    efv = np.array([r.efv for r in rows], dtype=float)
    assert np.all((efv > 0.05) & (efv < 0.6))
    # R is either a number with its confidence or unknown with a reason, never both
    for r in rows:
        assert (r.reaction_time_s is None) == (r.unknown_reason is not None) == (r.unknown_detail is not None)
        assert r.latency_ms >= r.face_ms >= 0
    assert summary["no_face_anywhere"] is False
    # the first 2 s calibrate: one reason code for all 50 frames, the progress only in the detail
    assert summary["unknown_reasons"] == {"calibrating": 50}
    assert len({r.unknown_detail for r in rows if r.unknown_reason == "calibrating"}) > 10
    events = json.loads((out / "events.json").read_text())
    for ev in events:
        assert ev["offset_s"] >= ev["onset_s"] and ev["duration_s"] == pytest.approx(
            ev["offset_s"] - ev["onset_s"]
        )


def test_generator_api_yields_frame_face_and_record(pipeline_cfg: DmsConfig) -> None:
    items = []
    pipe = DmsPipeline(pipeline_cfg)
    for item in iter_pipeline(VIDEOS / "id2_vcd_swwp2s.mpg", pipeline_cfg, pipeline=pipe):
        items.append(item)
        if len(items) == 5:
            break
    assert [i.record.frame_index for i in items] == [0, 1, 2, 3, 4]
    first = items[0]
    assert first.frame.image.shape == (288, 360, 3) and first.face.face_present
    assert first.face.landmarks is not None and first.face.landmarks.shape == (478, 3)
    assert first.record.efv == pytest.approx(first.features.efv, rel=1e-9)


def test_no_face_video_gives_no_face_records(tmp_path: Path, pipeline_cfg: DmsConfig) -> None:
    clip = tmp_path / "wall.avi"
    writer = cv2.VideoWriter(str(clip), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (160, 120))
    rng = np.random.default_rng(0)
    for _ in range(10):
        writer.write(cv2.GaussianBlur(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), (9, 9), 3))
    writer.release()
    records = list(iter_records(clip, pipeline_cfg))
    assert len(records) == 10
    assert not any(r.face_present for r in records)
    assert all(r.reaction_time_s is None and r.unknown_reason == "no_face" for r in records)
    assert all(r.efv is None and r.yaw_deg is None for r in records)
    summary = _run(SourceSpec(path=clip), tmp_path / "out", pipeline_cfg, progress=False)
    assert summary["no_face_anywhere"] is True and summary["face_present_fraction"] == 0.0


class _FakeCamera:
    """A camera that serves the frames of a clip (with a camera clock in ms) and then fails."""

    def __init__(self, clip: Path, n: int) -> None:
        self.cap = cv2.VideoCapture(str(clip))
        self.n, self.k = n, 0

    def isOpened(self) -> bool:
        return True

    def read(self) -> tuple[bool, Any]:
        if self.k >= self.n:
            return False, None
        self.k += 1
        time.sleep(0.04)  # 25 fps device
        return self.cap.read()

    def get(self, prop: int) -> float:
        return (
            5000.0 + 40.0 * self.k
            if prop == cv2.CAP_PROP_POS_MSEC
            else 25.0
            if prop == cv2.CAP_PROP_FPS
            else 0
        )

    def release(self) -> None:
        self.cap.release()


def test_camera_source_through_pipeline(tmp_path: Path, pipeline_cfg: DmsConfig) -> None:
    summary = _run(
        SourceSpec(camera=0),
        tmp_path,
        pipeline_cfg,
        capture_factory=lambda _i: _FakeCamera(CLIP, 12),
        progress=False,
    )
    rows = read_frames_csv(tmp_path / "frames.csv")
    assert summary["source_kind"] == "camera" and summary["live"] is True
    assert len(rows) + summary["dropped_frames"] == 12
    assert rows[0].timestamp_s == pytest.approx(5.04) and all(r.face_present for r in rows)


def test_image_folder_through_pipeline(tmp_path: Path, pipeline_cfg: DmsConfig) -> None:
    img = cv2.imread(str(TEST_DATA / "astronaut.png"))
    assert img is not None
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k:03d}.png"), img)
    records = list(iter_records(tmp_path, pipeline_cfg))
    assert [r.timestamp_s for r in records] == pytest.approx([0.0, 1 / 30, 2 / 30])
    assert all(r.face_present and r.num_faces >= 1 for r in records)
    # identical images give identical per-frame results in per_frame face mode
    assert records[0].efv == records[1].efv == records[2].efv


class _SlowFace:
    """Wraps the real face stage and sleeps, to make the live replay drop frames on purpose."""

    def __init__(self, inner: Any, delay_s: float) -> None:
        self.inner, self.delay_s = inner, delay_s

    def reset(self) -> None:
        self.inner.reset()

    def process(self, frame: np.ndarray) -> Any:
        time.sleep(self.delay_s)
        return self.inner.process(frame)


def _rows_by_index(path: Path) -> dict[int, dict[str, str]]:
    with path.open(newline="") as fh:
        return {int(r["frame_index"]): r for r in csv.DictReader(fh)}


def test_live_run_agrees_with_recorded_run_on_common_frames(
    recorded: tuple[Path, dict[str, Any]], pipeline_cfg: DmsConfig, tmp_path: Path
) -> None:
    rec_dir, _ = recorded
    base = DmsPipeline(pipeline_cfg)
    slow = DmsPipeline(pipeline_cfg, face_stage=_SlowFace(base.face_stage, 0.06))
    t0 = time.monotonic()
    summary = _run(SourceSpec(path=CLIP), tmp_path, pipeline_cfg, live=True, pipeline=slow, progress=False)
    elapsed = time.monotonic() - t0
    assert summary["live"] is True and summary["complete"] is True
    assert summary["dropped_frames"] >= 10  # 60+ ms per frame against a 40 ms frame period
    assert summary["frames_processed"] + summary["dropped_frames"] == 75
    assert elapsed < 8.0  # the 3 s replay does not fall behind by more than a few frames' work
    live_rows = _rows_by_index(tmp_path / "frames.csv")
    rec_rows = _rows_by_index(rec_dir / "frames.csv")
    assert live_rows.keys() < rec_rows.keys()
    for idx, row in live_rows.items():
        for col in PER_FRAME_COLUMNS:
            assert row[col] == rec_rows[idx][col], (idx, col)
    # live latency is from the frame's release, so it includes the deliberate 60 ms of face work
    assert summary["latency_ms"]["p50"] >= 60.0


def test_tracking_is_the_default_face_mode() -> None:
    assert load_config(None).pipeline.face_mode == "tracking"


def test_tracking_mode_is_available(pipeline_cfg: DmsConfig) -> None:
    cfg = dataclasses.replace(
        pipeline_cfg, pipeline=dataclasses.replace(pipeline_cfg.pipeline, face_mode="tracking")
    )
    records = list(iter_records(VIDEOS / "id2_vcd_swwp2s.mpg", cfg))
    assert len(records) == 75 and sum(r.face_present for r in records) >= 70
    assert records[0].detector_score is not None  # the detector ran on the first frame
    assert sum(r.detector_score is None for r in records) > 50  # then tracking carried the face


class _StallingCamera(_FakeCamera):
    """Serves a few frames, then every read hangs for 0.5 s and fails (an unplugged camera); on the second
    failed read it asks the run to stop, as a Ctrl-C would."""

    def __init__(self, clip: Path, n: int, stop: Any) -> None:
        super().__init__(clip, n)
        self.stop, self.stalls = stop, 0

    def read(self) -> tuple[bool, Any]:
        if self.k >= self.n:
            time.sleep(0.5)
            self.stalls += 1
            if self.stalls == 2:
                self.stop.reason = "SIGINT"
            return False, None
        return super().read()


def test_stop_request_ends_a_run_on_a_stalled_camera(tmp_path: Path, pipeline_cfg: DmsConfig) -> None:
    stop = StopFlag()
    summary = _run(
        SourceSpec(camera=0),
        tmp_path,
        pipeline_cfg,
        capture_factory=lambda _i: _StallingCamera(CLIP, 3, stop),
        stop=stop,
        progress=False,
    )
    # 30 failed reads x 0.5 s would end the camera "complete" after 15 s; the stop request ends it first
    assert summary["complete"] is False and summary["stopped_by"] == "SIGINT"
    assert 1 <= summary["frames_processed"] and summary["frames_processed"] + summary["dropped_frames"] <= 3
    assert len(read_frames_csv(tmp_path / "frames.csv")) == summary["frames_processed"]
