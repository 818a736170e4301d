"""The vision process's driver snapshot file (``hmvfas vision --driver-snapshot PATH``; :mod:`dms.state.snapshot`).

At the start (:func:`restore_driver`) the process reads PATH: a valid snapshot makes the pipeline start
calibrated (R from the first frame with a face); a missing file means "first process of this run" (calibrate, one
info line); a corrupt, foreign or older-version file means recalibrate, with one warning saying why. While it runs
(:class:`SnapshotKeeper`, a session hook) it writes the snapshot atomically once the driver is calibrated, when the
neutral pose (the road zone) becomes calibrated, every ``every_s`` seconds after that (the open-eye level and the
neutral pose drift slowly), and once more when the session ends. A failed write is one warning and the run goes
on (the next restart recalibrates).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

from dms.pipeline import DmsPipeline, PipelineItem
from dms.state.snapshot import DriverSnapshot, SnapshotError, read_snapshot, write_snapshot
from dms.state.temporal import DriverEvent

log = logging.getLogger("hmvfas.vision")


def restore_driver(pipeline: DmsPipeline, path: Path) -> DriverSnapshot | None:
    """Start ``pipeline`` from the snapshot at ``path`` when it is usable; the snapshot used, else None."""
    if not path.exists():
        log.info("no driver snapshot at %s yet: calibrating", path)
        return None
    try:
        snap = read_snapshot(path)
    except SnapshotError as exc:
        log.warning("driver snapshot not used, calibrating again: %s", exc)
        return None
    if not pipeline.restore_driver(snap):
        log.warning("driver snapshot not used, calibrating again: this pipeline's monitor cannot take it")
        return None
    age_s = time.time() - snap.saved_at_wall_s
    neutral = "neutral pose calibrated" if snap.neutral.calibrated else "neutral pose still to learn"
    log.info("driver calibration restored from %s (taken %.1f s ago; %s): no recalibration", path, age_s, neutral)
    return snap


class SnapshotKeeper:
    """A :class:`dms.session.SessionHook` that keeps the calibrated driver in ``path`` (see the module)."""

    def __init__(
        self, pipeline: DmsPipeline, path: Path, every_s: float = 5.0, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.pipeline = pipeline
        self.path = path
        self.every_s = every_s
        self._clock = clock
        self._last_s: float | None = None
        self._last_zone_learnt = False
        self._failed = False
        self.written = 0

    def on_item(self, item: PipelineItem) -> None:
        now = self._clock()
        zone_learnt = self.pipeline.states.neutral.calibrated
        due = self._last_s is None or now - self._last_s >= self.every_s or zone_learnt != self._last_zone_learnt
        if due:
            self._write(now, zone_learnt)

    def on_finish(self, events: list[DriverEvent]) -> None:
        self._write(self._clock(), self.pipeline.states.neutral.calibrated)

    def _write(self, now: float, zone_learnt: bool) -> None:
        snap = self.pipeline.driver_snapshot()
        if snap is None:  # still calibrating
            return
        self._last_s, self._last_zone_learnt = now, zone_learnt
        try:
            write_snapshot(self.path, snap)
        except OSError as exc:
            if not self._failed:
                log.warning("cannot write the driver snapshot %s (%s): a restart will recalibrate", self.path, exc)
            self._failed = True
            return
        self.written += 1
