"""The sources and the temporal stage behave bit for bit as before their split into readers and detectors.

The golden files were computed by tests/golden/make_golden.py on the code before the split: every decoded frame
(index, timestamp, pixel hash) of the sample clips, and every TemporalState and event of the temporal stage fed
with the features the pipeline computed on those clips and with a synthetic stream that has every event kind.
temporal.json was regenerated with ``make_golden --temporal-only`` (the same stored features) when the look-away
reference became the driver's neutral pose (issue 21): yaw_dev_deg / pitch_dev_deg and the synthetic look-aways'
peaks changed; every looking_away flag, looking_away_s and event boundary stayed the same.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from tests.golden.make_golden import (
    CLIPS,
    LOOPED_FRAMES,
    ROOT,
    features_from_json,
    run_monitor,
    source_digest,
    synthetic_stream,
)

GOLDEN = Path(__file__).resolve().parent / "golden"


def _load(name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((GOLDEN / name).read_text())
    return data


@pytest.mark.parametrize("clip", CLIPS)
def test_recorded_source_frames_unchanged(clip: str) -> None:
    assert source_digest(ROOT / "sample_videos" / clip) == _load("sources.json")[clip]


def test_looped_source_frames_unchanged() -> None:
    got = source_digest(ROOT / "sample_videos" / CLIPS[0], loop=True, limit=LOOPED_FRAMES)
    assert got == _load("sources.json")[f"{CLIPS[0]} (loop)"]


def test_temporal_stage_unchanged_on_a_synthetic_stream_with_every_event_kind() -> None:
    want = _load("temporal.json")["synthetic"]
    assert {e["kind"] for e in want["events"]} == {"blink", "long_closure", "yawn", "look_away"}
    assert run_monitor(synthetic_stream()) == want


@pytest.mark.parametrize("clip", CLIPS)
def test_temporal_stage_unchanged_on_recorded_clip_features(clip: str) -> None:
    want = _load("temporal.json")[clip]
    stream = [(ts, features_from_json(f), int(index)) for index, ts, f in want["features"]]
    assert run_monitor(stream) == {k: v for k, v in want.items() if k != "features"}
