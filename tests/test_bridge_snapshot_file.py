"""bridge.snapshot_file: a vision process restores the driver from its snapshot file (one warning when it cannot)
and keeps the file up to date (after calibration, then every few seconds, and at the end)."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from bridge.snapshot_file import SnapshotKeeper, restore_driver
from dms.state.snapshot import read_snapshot, write_snapshot
from tests.test_state_snapshot import SNAP, _frame, _pipeline


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_restore_uses_a_valid_file_and_warns_once_about_a_bad_one(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path / "driver.json"
    with caplog.at_level(logging.INFO, logger="hmvfas"):
        assert restore_driver(_pipeline(), path) is None  # the first process of a run: nothing yet
        path.write_text('{"kind": "driver_snapshot", "version": 0}')
        assert restore_driver(_pipeline(), path) is None
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and "calibrating again" in warnings[0] and "version 0" in warnings[0]
    write_snapshot(path, SNAP)
    pipe = _pipeline()
    assert restore_driver(pipe, path) == SNAP
    assert pipe.process(_frame(0)).estimate.reason is None  # R at the first frame


def test_keeper_writes_once_calibrated_then_every_period(tmp_path: Path) -> None:
    path = tmp_path / "driver.json"
    pipe, clock = _pipeline(), Clock()
    keeper = SnapshotKeeper(pipe, path, every_s=5.0, clock=clock)
    k = 0
    while not path.exists():  # nothing while calibrating; the first calibrated frame writes it
        item = pipe.process(_frame(k))
        keeper.on_item(item)
        assert path.exists() == (item.estimate.reason != "calibrating")
        k, clock.t = k + 1, clock.t + 1 / 30
    assert keeper.written == 1 and read_snapshot(path).eye_open_level == pytest.approx(0.30)
    t_written = clock.t - 1 / 30
    clock.t = t_written + 4.9  # not yet
    keeper.on_item(pipe.process(_frame(k)))
    assert keeper.written == 1
    clock.t = t_written + 5.0
    keeper.on_item(pipe.process(_frame(k + 1)))
    assert keeper.written == 2
    keeper.on_finish([])  # and once more at the end
    assert keeper.written == 3
