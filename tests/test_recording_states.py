"""Driver states, the controller's mode and hazard in Rerun: recorded through the real recorders, read back from
the .rrd (entity names from layout, values on the frames / steps where they change, labels, colours)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.recording import ControlRecorder, RecordingConfig, VisionRecorder, layout
from bridge.recording.vision import event_text, state_lines
from dms.records import FrameRecord
from dms.state.driver_states import StateEvent
from tests.recording_support import open_dataset, scalar, synthetic_control, synthetic_record, table, texts_of

T0 = 1_750_000_000.0
N_FRAMES = 30
N_STEPS = 40


def driver_record(i: int) -> FrameRecord:
    """A scripted driver: eyes off the road from frame 5, distracted from 10 (pre-alert at 12, alert at 20),
    back on the road at 25 (awareness recovering); gaze unknown on the first two frames."""
    away = i >= 5 and i < 25
    level = "alert" if 20 <= i < 25 else "pre_alert" if 12 <= i < 25 else "none"
    return replace(
        synthetic_record(i, T0),
        eyes_off_road=None if i < 2 else away,
        eyes_off_road_s=max(0.0, (i - 5) * 0.04) if away else 0.0,
        glance_away_window_s=0.04 * min(max(i - 5, 0), 20),
        distracted=10 <= i < 25,
        fatigue_level="drowsy" if i >= 28 else "none",
        unobserved=False,
        unresponsive=False,
        awareness=1.0 - 0.02 * min(max(i - 5, 0), 20) + 0.01 * max(i - 25, 0),
        warning_level=level,
        warning_reason=None if level == "none" else "eyes_off_road",
    )


def control_step(k: int) -> Any:
    """normal, fail-safe from step 10, a minimum-risk manoeuvre from 20 (hazard on), a held stop from 30; the
    driver's warning level given from step 5 (critical from 15)."""
    mode = "held_stop" if k >= 30 else "mrm" if k >= 20 else "failsafe" if k >= 10 else "normal"
    return replace(
        synthetic_control(k, T0, failsafe_from=10),
        mode=mode,
        reason=None if mode == "normal" else "driver unresponsive" if k >= 20 else "estimate stale",
        hazard=k >= 20,
        warning_level=None if k < 5 else "critical" if k >= 15 else "alert",
    )


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("states")
    vision = VisionRecorder(RecordingConfig(rrd_path=out / "vision.rrd", queue_policy="block"))
    for i in range(N_FRAMES):
        vision.log(driver_record(i))
    vision.log_events([StateEvent("distraction", 0.4, 1.0, 0.6, 10, 24, reason="long_glance")])
    vision.close()
    control = ControlRecorder(RecordingConfig(rrd_path=out / "control.rrd", queue_policy="block"))
    for k in range(N_STEPS):
        control.log_step(control_step(k))
    control.close()
    return {"vision": out / "vision.rrd", "control": out / "control.rrd"}


def _changes(df: Any, path: str, index: str) -> list[tuple[Any, str]]:
    """(index value, state) of each StateChange row of ``path`` ('' for a reset)."""
    col = f"/{path}:StateChange:state"
    out = []
    for t, cell in zip(df[index], df[col], strict=True):
        if cell is None or (isinstance(cell, float) and np.isnan(cell)):
            continue
        values = list(np.asarray(cell).reshape(-1))
        out.append((t, str(values[0]) if values else ""))
    return out


def _static(ds: Any, path: str, archetype: str, component: str) -> list[Any]:
    df = ds.filter_contents([f"/{path}"]).reader(index=None).to_pandas()
    return list(np.asarray(df[f"/{path}:{archetype}:{component}"].iloc[0]).reshape(-1))


def test_driver_state_lanes_change_where_the_states_change(rec: dict[str, Path]) -> None:
    with open_dataset(rec["vision"]) as ds:
        df = table(ds, [f"/{layout.DRIVER_STATE}/**", f"/{layout.ATTENTION}/**"], "frame")
        assert _changes(df, layout.WARNING_LEVEL, "frame") == [(0, "none"), (12, "pre_alert"), (20, "alert"),
                                                              (25, "none")]
        assert _changes(df, layout.DISTRACTED, "frame") == [(0, "false"), (10, "true"), (25, "false")]
        assert _changes(df, layout.EYES_OFF_ROAD, "frame") == [(0, "unknown"), (2, "false"), (5, "true"),
                                                              (25, "false")]
        assert _changes(df, layout.FATIGUE_LEVEL, "frame") == [(0, "none"), (28, "drowsy")]
        assert _changes(df, layout.UNRESPONSIVE, "frame") == [(0, "false")]
        assert _changes(df, layout.UNOBSERVED, "frame") == [(0, "false")]
        # awareness on every frame, the value of the record
        got = [scalar(c) for c in df.set_index("frame").loc[list(range(N_FRAMES)),
                                                              f"/{layout.AWARENESS}:Scalars:scalars"]]
        assert got == pytest.approx([driver_record(i).awareness for i in range(N_FRAMES)])
        # the lanes' labels and colours (static), as layout.STATES spells them
        assert _static(ds, layout.WARNING_LEVEL, "StateConfiguration", "labels") == [
            "none", "pre-alert", "alert", "critical"]
        red = (235 << 24) | (40 << 16) | (40 << 8) | 0xFF
        assert _static(ds, layout.WARNING_LEVEL, "StateConfiguration", "colors")[-1] == red
        ev = table(ds, [f"/{layout.VISION_EVENTS}"], "frame")
        texts = texts_of(ev[f"/{layout.VISION_EVENTS}:TextLog:text"])
    # one line per frame: frame 10 is also where the synthetic record's R becomes known
    assert "R estimate available; distracted" in texts and "warning pre_alert: eyes_off_road" in texts
    assert "warning alert: eyes_off_road" in texts and "fatigue drowsy" in texts
    assert "warning none; no longer distracted" in texts
    assert "distraction (long_glance) at 0.40 s lasting 600 ms (frame 10)" in texts


def test_control_mode_hazard_and_warning_lanes(rec: dict[str, Path]) -> None:
    with open_dataset(rec["control"]) as ds:
        df = table(ds, [f"/{layout.CONTROL_STATE}/**"], "sim_time")
        df["k"] = [round(t.total_seconds() / 0.04) for t in df["sim_time"]]
        assert _changes(df, layout.MODE, "k") == [(0, "normal"), (10, "failsafe"), (20, "mrm"), (30, "held_stop")]
        assert _changes(df, layout.HAZARD, "k") == [(0, "false"), (20, "true")]
        # no condition given: a reset (a gap in the lane), then the levels
        assert _changes(df, layout.CONTROL_WARNING, "k") == [(0, ""), (5, "alert"), (15, "critical")]
        assert _static(ds, layout.MODE, "StateConfiguration", "values") == ["normal", "failsafe", "mrm", "held_stop"]
        ev = table(ds, [f"/{layout.CONTROL_EVENTS}"], "sim_time")
        texts = texts_of(ev[f"/{layout.CONTROL_EVENTS}:TextLog:text"])
        levels = texts_of(ev[f"/{layout.CONTROL_EVENTS}:TextLog:level"])
    assert texts == ["mode start -> normal", "mode normal -> failsafe: estimate stale",
                     "mode failsafe -> mrm: driver unresponsive", "mode mrm -> held_stop: driver unresponsive"]
    assert levels == ["INFO", "WARN", "WARN", "WARN"]


def test_series_labels_and_colours(rec: dict[str, Path]) -> None:
    """eta is named the machine's authority; R and the R the controller used are drawn in different colours."""
    with open_dataset(rec["control"]) as ds:
        assert _static(ds, layout.ETA, "SeriesLines", "names") == ["eta (machine authority)"]
        used = _static(ds, layout.CONTROL_R, "SeriesLines", "colors")
    with open_dataset(rec["vision"]) as ds:
        r = _static(ds, layout.REACTION_TIME, "SeriesLines", "colors")
    assert used != r
    assert layout.SERIES[layout.CONTROL_R][1] != layout.SERIES[layout.REACTION_TIME][1]
    assert "driver" not in layout.SERIES[layout.ETA][0]


def test_state_lines_and_event_text_by_hand() -> None:
    a, b = driver_record(11), driver_record(12)
    assert state_lines(a, b) == [("warning pre_alert: eyes_off_road", "WARN")]
    assert state_lines(driver_record(9), driver_record(10)) == [("distracted", "WARN")]
    assert state_lines(None, synthetic_record(0, T0)) == []  # no states computed: nothing to say
    ev = StateEvent("warning", 2.0, 3.5, 1.5, 50, 86, level="alert", reason="eyes_off_road")
    assert event_text(ev) == ("warning (alert, eyes_off_road) at 2.00 s lasting 1500 ms (frame 50)", "WARN")


def test_controller_event_lines_carry_their_simulation_time(tmp_path: Path) -> None:
    """As StepDriver logs a mode change: the event line, then the step; the table's time column is sim_time."""
    control = ControlRecorder(RecordingConfig(rrd_path=tmp_path / "c.rrd", queue_policy="block"))
    for k in range(N_STEPS):
        if k == 20:
            control.log_event("t=0.80 s: failsafe -> mrm (driver unresponsive)", warn=True, sim_time_s=0.8)
        control.log_step(control_step(k))
    control.close()
    with open_dataset(tmp_path / "c.rrd") as ds:
        ev = table(ds, [f"/{layout.CONTROL_EVENTS}"], "sim_time")
    rows = [(t.total_seconds(), txt) for t, txt in zip(ev["sim_time"], ev[f"/{layout.CONTROL_EVENTS}:TextLog:text"],
                                                       strict=True) if txt is not None and not isinstance(txt, float)]
    assert [(t, str(np.asarray(x).reshape(-1)[0])) for t, x in rows] == [
        (0.8, "t=0.80 s: failsafe -> mrm (driver unresponsive)")]
