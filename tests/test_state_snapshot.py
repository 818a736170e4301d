"""dms.state.snapshot: the calibrated driver carried to a restarted vision process (round trip, strict validation,
and a restored pipeline that estimates R on its first frame instead of recalibrating)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from dms.config import load_config
from dms.features import FrameFeatures
from dms.pipeline import DmsPipeline
from dms.sources import Frame
from dms.state.attention import UNKNOWN_NEUTRAL, NeutralPose
from dms.state.snapshot import (
    SNAPSHOT_VERSION,
    DriverSnapshot,
    SnapshotError,
    read_snapshot,
    write_snapshot,
)
from dms.state.temporal import DriverMonitor, TemporalConfig
from models.types import FrameResult

OPEN = 0.30
SNAP = DriverSnapshot(
    calibration_open_level=0.31,
    mfv_baseline=0.05,
    h_f_baseline=2.0,
    eye_open_level=0.30,
    closed_ratio=0.40,
    neutral=NeutralPose(head_yaw_deg=2.0, head_pitch_deg=-6.0, gaze_yaw_deg=3.0, gaze_pitch_deg=-8.0, calibrated=True),
    saved_at_wall_s=1.7e9,
)


def feat(efv: float = OPEN, yaw: float = 0.0, pitch: float = 0.0) -> FrameFeatures:
    return FrameFeatures(efv, efv, efv, 0.05, 2.0, yaw, pitch, 0.0, 80.0, 0.95)


def test_round_trip_through_a_file(tmp_path: Path) -> None:
    path = write_snapshot(tmp_path / "driver.json", SNAP)
    assert read_snapshot(path) == SNAP
    obj = json.loads(path.read_text())
    assert obj["kind"] == "driver_snapshot" and obj["version"] == SNAPSHOT_VERSION
    unknown = DriverSnapshot(**{**vars(SNAP), "neutral": UNKNOWN_NEUTRAL})  # NaN angles travel as null
    back = read_snapshot(write_snapshot(tmp_path / "b.json", unknown)).neutral
    assert not back.calibrated and all(math.isnan(v) for v in (back.head_yaw_deg, back.gaze_pitch_deg))


def _edited(**changes: object) -> dict[str, object]:
    obj = SNAP.to_dict()
    obj.update(changes)
    return obj


@pytest.mark.parametrize(
    ("obj", "says"),
    [
        (_edited(version=0), "version 0"),
        (_edited(version=True), "version True"),
        (_edited(kind="other"), "kind 'other'"),
        (_edited(extra=1), "unknown field extra"),
        ({k: v for k, v in SNAP.to_dict().items() if k != "closed_ratio"}, "missing field closed_ratio"),
        (_edited(eye_open_level=0.0), "eye_open_level=0 outside (0, inf]"),
        (_edited(closed_ratio=1.0), "closed_ratio=1 outside (0, 1)"),
        (_edited(mfv_baseline="0.05"), "mfv_baseline must be a finite number"),
        (_edited(h_f_baseline=True), "h_f_baseline must be a finite number"),
        (_edited(head={"yaw_deg": 1.0, "pitch_deg": 0.0}), "unknown field head"),  # version 1's own head pose
        (_edited(version=1), "version 1"),
        (_edited(neutral=[1, 2]), "neutral must be an object"),
        (_edited(neutral={**SNAP.neutral.to_dict(), "gaze_yaw_deg": None}), "a calibrated pose needs every angle"),
        ([1, 2], "not a JSON object"),
    ],
)
def test_every_field_is_validated(obj: object, says: str) -> None:
    with pytest.raises(SnapshotError, match=None) as info:
        DriverSnapshot.from_dict(obj)
    assert says in str(info.value)


@pytest.mark.parametrize(
    ("content", "says"),
    [
        (b"", "not JSON"),
        (b'{"kind": "driver_snapshot", "version": 1, "x": NaN}', "NaN is not allowed"),
        (b"\xff\xfe", "not JSON"),
        (b"x" * 70000, "larger than"),
    ],
)
def test_corrupt_files_are_one_line_errors(tmp_path: Path, content: bytes, says: str) -> None:
    path = tmp_path / "driver.json"
    path.write_bytes(content)
    with pytest.raises(SnapshotError) as info:
        read_snapshot(path)
    assert says in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(SnapshotError, match="no snapshot at"):
        read_snapshot(tmp_path / "missing.json")


def test_restored_monitor_is_calibrated_with_the_given_levels() -> None:
    cfg = TemporalConfig(closed_eye_ratio=0.45)
    m = DriverMonitor(cfg)
    m.restore_calibration(SNAP.baselines, SNAP.eye_open_level, SNAP.closed_ratio)
    s = m.update(0.0, feat(efv=0.21, yaw=30.0, pitch=-12.5))
    assert s.calibrated and s.calibration_progress == 1.0
    # closure = (1 - EFV / level) / (1 - closed_ratio) = (1 - 0.7) / 0.6 = 0.5
    assert s.eye_closure == pytest.approx(0.5)
    # restored without a neutral pose and the eyes half shut (closed by close_ratio 0.8): no neutral sample yet
    assert math.isnan(s.yaw_dev_deg) and not s.neutral.calibrated and not s.looking_away
    m = DriverMonitor(cfg)
    m.restore_calibration(SNAP.baselines, SNAP.eye_open_level, SNAP.closed_ratio, SNAP.neutral)
    s = m.update(0.0, feat(efv=0.21, yaw=30.0, pitch=-12.5))
    # the head against the restored neutral pose's head part (2, -6), not its gaze part (3, -8)
    assert (s.yaw_dev_deg, s.pitch_dev_deg, s.looking_away) == (28.0, -6.5, False)  # within 30 and 20 deg
    s = m.update(0.1, feat(efv=0.21, yaw=33.0, pitch=-12.5))
    assert s.yaw_dev_deg == 31.0 and s.looking_away and s.looking_away_s == 0.0  # beyond 30 deg: at once
    with pytest.raises(Exception, match="before the first frame"):
        m.restore_calibration(SNAP.baselines, 0.3, 0.4)


class _Face:
    def process(self, frame_bgr: np.ndarray) -> FrameResult:
        return FrameResult(face_present=True, num_faces=1, presence_score=0.95)

    def reset(self) -> None:
        pass


def _pipeline() -> DmsPipeline:
    return DmsPipeline(load_config(None), face_stage=_Face(), features_fn=lambda face: feat(), device="cpu")


def _frame(i: int, fps: float = 30.0) -> Frame:
    return Frame(i, i / fps, np.zeros((4, 4, 3), np.uint8), 0.0)


def test_a_restarted_pipeline_estimates_on_its_first_frame() -> None:
    first = _pipeline()
    calibration_s = first.config.temporal.calibration_s
    assert first.driver_snapshot() is None  # nothing to carry before the driver is calibrated
    n_cal = 0
    while first.process(_frame(n_cal)).estimate.reason == "calibrating":
        n_cal += 1
    assert n_cal / 30.0 == pytest.approx(calibration_s, abs=2 / 30.0)  # a fresh process needs calibration_s
    snap = first.driver_snapshot()
    assert snap is not None
    assert snap.calibration_open_level == pytest.approx(OPEN) and snap.eye_open_level == pytest.approx(OPEN)
    assert (snap.neutral.head_yaw_deg, snap.neutral.head_pitch_deg) == (0.0, 0.0) and snap.neutral.calibrated

    second = _pipeline()
    assert second.restore_driver(snap)
    item = second.process(_frame(0))
    assert item.estimate.reason is None and item.estimate.reaction_time_s is not None
    assert math.isfinite(item.estimate.reaction_time_s)
    assert item.state.open_eye_level == pytest.approx(OPEN)


def test_restored_neutral_pose_and_its_road_zone_are_used_at_once() -> None:
    pipe = _pipeline()
    assert pipe.restore_driver(SNAP)
    assert isinstance(pipe.monitor, DriverMonitor) and pipe.monitor.neutral == SNAP.neutral
    status = pipe.process(_frame(0)).status  # the road zone is centred on the neutral gaze at once
    assert status is not None and (status.road_yaw_deg, status.road_pitch_deg, status.road_zone_learnt) == (
        3.0,
        -8.0,
        True,
    )
    snap = pipe.driver_snapshot()
    assert snap is not None and snap.neutral == SNAP.neutral
