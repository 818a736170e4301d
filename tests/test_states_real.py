"""Driver states on real video (issue 14 item 7): the whole pipeline, then frames.csv, events.json, summary.json.

- ``000009M_FTN`` (research data): two labelled long closures of ~0.7 s (tag frames 3-23 and 61-80) are
  microsleeps, nothing is sleep, unresponsive or a distraction.
- ``grid_joined_covered.mp4``: its 1.6 s covered-camera stretch is a no-face interval, ``unobserved`` from 1 s
  into it until the face is back; it is not sleep and not unresponsive (that needs 6 s); no warning at all.
- The alert GRID speakers (``sample_videos/*.mpg``): no distraction, no fatigue, no warning.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from dms.config import load_config
from dms.outputs import read_frames_csv
from dms.pipeline import DmsPipeline
from dms.records import FrameRecord
from dms.session import SessionOptions, parse_source, run_session
from tests.data_paths import SAMPLES, shared

GRID_SPEAKERS = sorted(p.name for p in SAMPLES.glob("*.mpg"))


@dataclass(frozen=True)
class Run:
    records: list[FrameRecord]
    events: list[dict[str, Any]]
    summary: dict[str, Any]

    def kind(self, kind: str) -> list[dict[str, Any]]:
        return [e for e in self.events if e["kind"] == kind]


@pytest.fixture(scope="module")
def pipeline_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    cache: dict[Path, Run] = {}

    def run(path: Path) -> Run:
        if path not in cache:
            out = tmp_path_factory.mktemp(path.stem)
            cfg = load_config(None)
            run_session(
                parse_source(str(path)), cfg, SessionOptions(out_dir=out), pipeline=DmsPipeline(cfg, device="cpu")
            )
            cache[path] = Run(
                read_frames_csv(out / "frames.csv"),
                json.loads((out / "events.json").read_text()),
                json.loads((out / "summary.json").read_text()),
            )
        return cache[path]

    return run


def _overlaps(ev: dict[str, Any], first: int, last: int, slack: int = 3) -> bool:
    return bool(ev["onset_frame"] <= last + slack and ev["last_frame"] >= first - slack)


def test_the_long_closures_of_000009m_ftn_are_microsleeps(pipeline_run: Any) -> None:
    run = pipeline_run(shared("videos", "000009M_FTN.avi"))
    micro = run.kind("microsleep")
    assert len(micro) == 2
    assert _overlaps(micro[0], 3, 23) and _overlaps(micro[1], 61, 80)
    assert all(0.5 <= e["duration_s"] < 3.0 for e in micro)
    for kind in ("sleep", "unresponsive", "unobserved", "distraction", "drowsy"):
        assert not run.kind(kind), kind
    assert run.summary["driver_states"]["max_fatigue_level"] == "microsleep"
    # the second closure is seen live (after calibration): the column says microsleep on its frames
    marked = [r.frame_index for r in run.records if r.fatigue_level == "microsleep"]
    assert marked and all(61 - 3 <= i <= 80 + 3 for i in marked)
    # and a fatigue warning with its reason
    assert [(w["level"], w["reason"]) for w in run.kind("warning")] == [("pre_alert", "microsleep")]


def test_the_covered_camera_stretch_is_unobserved_not_sleep_nor_unresponsive(pipeline_run: Any) -> None:
    run = pipeline_run(SAMPLES / "grid_joined_covered.mp4")
    no_face = [r for r in run.records if not r.face_present]
    start = no_face[0].timestamp_s
    back = next(r for r in run.records if r.timestamp_s > start and r.face_present)
    assert back.timestamp_s - start == pytest.approx(1.6, abs=0.05)  # the 1.6 s stretch (one in this clip)
    (unobs,) = run.kind("unobserved")
    assert unobs["onset_s"] == pytest.approx(start + 1.0, abs=0.041)  # the first frame 1 s into it (25 fps)
    assert unobs["offset_s"] == pytest.approx(back.timestamp_s, abs=1e-6)  # (frames.csv: 6 decimals)
    for kind in ("sleep", "microsleep", "unresponsive", "distraction", "drowsy", "warning"):
        assert not run.kind(kind), kind
    assert all(r.unresponsive is False and r.fatigue_level == "none" for r in run.records)
    assert max(r.unresponsive_s or 0.0 for r in run.records) < 2.0
    assert run.summary["driver_states"]["frames_unobserved"] > 0


@pytest.mark.parametrize("clip", GRID_SPEAKERS)
def test_alert_grid_speakers_get_no_distraction_or_fatigue_warning(pipeline_run: Any, clip: str) -> None:
    run = pipeline_run(SAMPLES / clip)
    for kind in ("distraction", "drowsy", "microsleep", "sleep", "unresponsive", "warning"):
        assert not run.kind(kind), kind
    states = run.summary["driver_states"]
    assert states["max_warning_level"] == "none" and states["max_fatigue_level"] == "none"
    assert all(r.road_zone_learnt is not None and r.gaze_yaw_deg is not None for r in run.records)
    assert run.records[-1].road_zone_learnt is True
