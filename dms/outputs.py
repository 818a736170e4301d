"""Run outputs: ``frames.csv``, ``events.json`` and ``summary.json``, written atomically.

Rows are appended to a hidden work file in the output folder as frames finish; at every checkpoint (every
``checkpoint_s`` seconds, and when the run ends for any reason) the work file is copied to a temporary file
in the same folder and moved over ``frames.csv``, and ``events.json`` / ``summary.json`` are rewritten the same
way (:mod:`control.infra.atomic`: fsync, ``os.replace``). A reader therefore sees either the previous or the next
complete file, never a half-written one. The final checkpoint renames the work file onto ``frames.csv`` (no
copy, so it needs no free space). An interrupted run (Ctrl-C, SIGTERM) closes with ``summary.json`` marked
``"complete": false`` and every frame finished so far in ``frames.csv``.

A failed write or checkpoint (disk full, permission, a vanished folder) raises
:class:`~control.infra.outputs.OutputWriteError` (one line; ``hmvfas`` exits 1). The work file is never deleted
after a failure: it is cut back to its last complete row and renamed onto ``frames.csv`` (``summary.json``
marked ``stopped_by: "write error"`` when it still fits, its counts taken from the rows kept, so the two agree
even when rows buffered in memory were lost), or, when even the rename fails, kept under its own name; the
message says how many rows were kept and where.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, is_dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from control.infra.atomic import atomic_target, atomic_write, commit
from control.infra.outputs import OutputWriteError, count_complete_rows, describe_os_error
from control.infra.provenance import PROVENANCE_KEY
from dms.columnar import FRAME_FORMATS, FramesParquetWriter, LandmarksWriter
from dms.errors import DmsError
from dms.records import COLUMNS, FrameRecord
from dms.state.awareness import WARNING_LEVELS
from dms.state.driver_states import FATIGUE_LEVELS, StateEvent
from dms.state.temporal import DriverEvent
from models.types import FrameResult

FRAMES_CSV = "frames.csv"
EVENTS_JSON = "events.json"
SUMMARY_JSON = "summary.json"


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write(path, json.dumps(_jsonable(obj), indent=2, sort_keys=False) + "\n")


def _jsonable(obj: Any) -> Any:
    if is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(asdict(obj))
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def read_frames_csv(path: Path) -> list[FrameRecord]:
    """Parse a ``frames.csv`` back into records."""
    with path.open(newline="", encoding="utf-8") as fh:
        return [FrameRecord.from_row(row) for row in csv.DictReader(fh)]


def percentiles(values: Iterable[float], qs: tuple[float, ...] = (50.0, 90.0, 99.0)) -> dict[str, float | None]:
    arr = np.asarray(list(values), dtype=float)
    out: dict[str, float | None] = {}
    for q in qs:
        out[f"p{q:g}"] = float(np.percentile(arr, q)) if arr.size else None
    out["max"] = float(arr.max()) if arr.size else None
    out["mean"] = float(arr.mean()) if arr.size else None
    return out


@dataclass
class SummaryAccumulator:
    """Running aggregates over records (O(1) per frame except the latency samples kept for percentiles)."""

    frames: int = 0
    face_frames: int = 0
    calibrated_frames: int = 0
    known_r: int = 0
    r_sum_s: float = 0.0
    perclos_sum: float = 0.0
    perclos_n: int = 0
    last_perclos: float | None = None
    first_ts_s: float | None = None
    last_ts_s: float | None = None
    stage_ms_sum: dict[str, float] = field(default_factory=dict)
    latency_ms: list[float] = field(default_factory=list)
    reasons: dict[str, int] = field(default_factory=dict)
    max_fatigue: int = 0  # index into FATIGUE_LEVELS over the run
    max_warning: int = 0  # index into WARNING_LEVELS
    min_awareness: float | None = None
    state_frames: dict[str, int] = field(default_factory=dict)  # frames with distracted / unobserved / ...

    def _add_states(self, r: FrameRecord) -> None:
        if r.fatigue_level in FATIGUE_LEVELS:
            self.max_fatigue = max(self.max_fatigue, FATIGUE_LEVELS.index(r.fatigue_level))
        if r.warning_level in WARNING_LEVELS:
            self.max_warning = max(self.max_warning, WARNING_LEVELS.index(r.warning_level))
        if r.awareness is not None:
            self.min_awareness = r.awareness if self.min_awareness is None else min(self.min_awareness, r.awareness)
        for name in ("distracted", "unobserved", "unresponsive", "eyes_off_road"):
            if getattr(r, name):
                self.state_frames[name] = self.state_frames.get(name, 0) + 1

    def driver_states(self) -> dict[str, Any]:
        """The run's worst driver state and warning level (summary.json ``driver_states``)."""
        return {
            "max_fatigue_level": FATIGUE_LEVELS[self.max_fatigue],
            "max_warning_level": WARNING_LEVELS[self.max_warning],
            "min_awareness": self.min_awareness,
            "frames_distracted": self.state_frames.get("distracted", 0),
            "frames_eyes_off_road": self.state_frames.get("eyes_off_road", 0),
            "frames_unobserved": self.state_frames.get("unobserved", 0),
            "frames_unresponsive": self.state_frames.get("unresponsive", 0),
        }

    def add(self, r: FrameRecord) -> None:
        self._add_states(r)
        self.frames += 1
        self.face_frames += r.face_present
        self.calibrated_frames += r.calibrated
        if r.reaction_time_s is not None:
            self.known_r += 1
            self.r_sum_s += r.reaction_time_s
        elif r.unknown_reason:
            key = r.unknown_reason  # a code: the detail ("calibrating (40 %)") is in frames.csv
            self.reasons[key] = self.reasons.get(key, 0) + 1
        if r.perclos is not None:
            self.perclos_sum += r.perclos
            self.perclos_n += 1
            self.last_perclos = r.perclos
        if self.first_ts_s is None:
            self.first_ts_s = r.timestamp_s
        self.last_ts_s = r.timestamp_s
        for name in ("decode_ms", "face_ms", "features_ms", "estimate_ms"):
            self.stage_ms_sum[name] = self.stage_ms_sum.get(name, 0.0) + getattr(r, name)
        self.latency_ms.append(r.latency_ms)


def _cut_to_last_row(path: Path) -> int:
    """Truncate ``path`` after its last newline (a write cut short leaves half a row); returns the rows kept.
    Truncating frees space, so it works on a full disk."""
    size = path.stat().st_size
    with path.open("r+b") as fh:
        end = size
        while end > 0:
            start = max(end - (1 << 16), 0)
            fh.seek(start)
            chunk = fh.read(end - start)
            nl = chunk.rfind(b"\n")
            if nl >= 0:
                end = start + nl + 1
                break
            end = start
        fh.truncate(end)
    return count_complete_rows(path)


class RunWriter:
    """Writes one run's output folder; use as a context manager around the record loop.

    ``write(record)`` appends a row; ``add_events`` records finished events; ``close(complete=...)`` (or
    leaving the ``with`` block) makes the final checkpoint. Leaving by an exception marks the run incomplete
    with the exception's name as ``stopped_by`` unless :meth:`mark_stopped` said otherwise.
    """

    def __init__(
        self,
        out_dir: Path,
        *,
        info: Mapping[str, Any] | None = None,
        checkpoint_s: float = 2.0,
        frames_format: str = "csv",
        landmarks: bool = False,
    ) -> None:
        self.out_dir = Path(out_dir)
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise DmsError(f"cannot create output folder {self.out_dir}: {exc.strerror}") from exc
        if not os.access(self.out_dir, os.W_OK):
            raise DmsError(f"output folder {self.out_dir} is not writable")
        self.info: dict[str, Any] = dict(info or {})
        self.checkpoint_s = checkpoint_s
        self.acc = SummaryAccumulator()
        self.events: list[dict[str, Any]] = []
        self.extra: dict[str, Any] = {}
        self._stopped_by: str | None = None
        self._t0_wall = time.time()
        self._t0 = time.monotonic()

        if frames_format not in FRAME_FORMATS:
            raise DmsError(f"unknown frames format {frames_format!r}; use one of {', '.join(FRAME_FORMATS)}")
        self.frames_format = frames_format
        self.info["frames_file"] = FRAMES_CSV if frames_format == "csv" else "frames.parquet"
        # what produced the run (dms.provenance), kept last in summary.json and in the Parquet files' metadata
        self.provenance: dict[str, Any] | None = self.info.pop(PROVENANCE_KEY, None)
        self._parquet = FramesParquetWriter(self.out_dir, self.provenance) if frames_format == "parquet" else None
        self._landmarks = LandmarksWriter(self.out_dir, self.provenance) if landmarks else None
        if landmarks:
            self.info["landmarks_file"] = "landmarks.parquet"
        self._work = self.out_dir / f".{FRAMES_CSV}.work"
        self._fh = self._work.open("w", newline="", encoding="utf-8") if self._parquet is None else None
        self._csv = (
            csv.DictWriter(self._fh, fieldnames=list(COLUMNS), lineterminator="\n") if self._fh is not None else None
        )
        if self._csv is not None:
            self._csv.writeheader()
        self._last_ckpt = time.monotonic()
        self._closed = False
        self._failed: OutputWriteError | None = None
        self.last_summary: dict[str, Any] = {}
        self.checkpoint(complete=False)

    # -- feeding
    def write(self, record: FrameRecord, face: FrameResult | None = None) -> None:
        """Append one frame; ``face`` (the face stage's result) feeds ``landmarks.parquet`` when enabled.

        A failed write (disk full, permission, a vanished folder) raises :class:`OutputWriteError` (one line);
        :meth:`close` then keeps every row written so far (see :meth:`close`)."""
        if self._failed is not None:
            raise self._failed
        try:
            if self._csv is not None:
                self._csv.writerow(record.to_row())
            if self._parquet is not None:
                self._parquet.write(record)
            if self._landmarks is not None:
                self._landmarks.write(record, face if face is not None else FrameResult.no_face("not recorded"))
        except OSError as exc:
            raise self._fail(exc) from None
        self.acc.add(record)
        if time.monotonic() - self._last_ckpt >= self.checkpoint_s:
            self.checkpoint(complete=False)

    def add_events(self, events: Iterable[DriverEvent | StateEvent]) -> None:
        """Completed driver events and driver-state events, written to events.json with the next checkpoint
        (their field names)."""
        self.events.extend(asdict(ev) for ev in events)

    def mark_stopped(self, reason: str) -> None:
        """Name why the run is stopping early (e.g. "SIGTERM", "KeyboardInterrupt")."""
        self._stopped_by = reason

    # -- checkpoints
    def _fail(self, exc: OSError) -> OutputWriteError:
        self._failed = OutputWriteError(f"cannot write to {self.out_dir}: {describe_os_error(exc)}")
        self._stopped_by = "write error"
        return self._failed

    def checkpoint(self, *, complete: bool, final: bool = False) -> None:
        """Publish the rows so far (a copy of the work file; ``final``: the work file itself, renamed, which
        needs no free space) and rewrite events.json / summary.json. Raises :class:`OutputWriteError`."""
        if self._failed is not None:
            raise self._failed
        try:
            if self._fh is not None:
                self._fh.flush()
                target = self.out_dir / FRAMES_CSV
                if final:
                    # the summary first: when it does not fit, the work file is still there for the salvage,
                    # which renames it onto frames.csv (freeing the last copy's space) and then writes a summary
                    # of exactly the rows kept; frames.csv renamed first would leave the older summary beside it
                    self._write_summary(complete)
                    self._fh.close()
                    self._fh = None
                    commit(self._work, target)
                    self._last_ckpt = time.monotonic()
                    return
                with atomic_target(target) as tmp:
                    shutil.copyfile(self._work, tmp)
            self._write_summary(complete)
        except OSError as exc:
            raise self._fail(exc) from None
        self._last_ckpt = time.monotonic()

    def _write_summary(self, complete: bool) -> None:
        atomic_write_json(self.out_dir / EVENTS_JSON, self.events)
        self.last_summary = self.summary(complete=complete)
        atomic_write_json(self.out_dir / SUMMARY_JSON, self.last_summary)

    def summary(self, *, complete: bool) -> dict[str, Any]:
        a = self.acc
        elapsed = time.monotonic() - self._t0
        counts: dict[str, int] = {}
        durations: dict[str, float] = {}
        for ev in self.events:
            kind = str(ev.get("kind", "?"))
            counts[kind] = counts.get(kind, 0) + 1
            durations[kind] = durations.get(kind, 0.0) + float(ev.get("duration_s") or 0.0)
        span_s = (a.last_ts_s - a.first_ts_s) if a.first_ts_s is not None and a.last_ts_s is not None else 0.0
        minutes = span_s / 60.0
        rates = {k: (v / minutes if minutes > 0 else None) for k, v in counts.items()}
        out: dict[str, Any] = dict(self.info)
        out.update(
            {
                "complete": complete,
                "stopped_by": None if complete else self._stopped_by,
                "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(self._t0_wall)),
                "frames_processed": a.frames,
                "frames_with_face": a.face_frames,
                "face_present_fraction": (a.face_frames / a.frames) if a.frames else None,
                "no_face_anywhere": a.frames > 0 and a.face_frames == 0,
                "frames_calibrated": a.calibrated_frames,
                "frames_with_r": a.known_r,
                "mean_reaction_time_s": (a.r_sum_s / a.known_r) if a.known_r else None,
                "unknown_reasons": dict(sorted(a.reasons.items())),
                "mean_perclos": (a.perclos_sum / a.perclos_n) if a.perclos_n else None,
                "final_perclos": a.last_perclos,
                "source_span_s": span_s,
                "event_counts": counts,
                "event_total_duration_s": durations,
                "events_per_minute": rates,
                "driver_states": a.driver_states(),
                "wall_elapsed_s": elapsed,
                "processing_fps": (a.frames / elapsed) if elapsed > 0 else None,
                "mean_stage_ms": {k: v / a.frames for k, v in a.stage_ms_sum.items()} if a.frames else {},
                "latency_ms": percentiles(a.latency_ms),
            }
        )
        out.update(self.extra)
        if self.provenance is not None:
            out[PROVENANCE_KEY] = self.provenance
        return out

    def close(self, *, complete: bool) -> None:
        """The final checkpoint. After a failed write or checkpoint the work file is never deleted: it is cut
        back to its last complete row and renamed onto ``frames.csv`` (a rename needs no free space), or kept
        under its own name when even that fails; then :class:`OutputWriteError` says what was kept."""
        if self._closed:
            return
        self._closed = True
        if self._failed is None:
            try:
                for columnar in (self._parquet, self._landmarks):
                    if columnar is not None:
                        columnar.close()  # the Parquet files appear now, before the summary that names them
                self.checkpoint(complete=complete, final=True)
            except OSError as exc:
                self._fail(exc)
            except OutputWriteError:
                pass
            except BaseException:
                self._close_work()
                raise
        if self._failed is None:
            self._close_work()
            self._work.unlink(missing_ok=True)  # only left when the final checkpoint was not a rename
            return
        raise self._salvage(self._failed)

    def _close_work(self) -> None:
        if self._fh is not None:
            try:
                self._fh.close()
            except OSError:
                pass  # the rows that did reach the file are kept
            self._fh = None

    def _salvage(self, failed: OutputWriteError) -> OutputWriteError:
        """Keep every complete row after a failed write; the error, saying what was kept."""
        self._close_work()
        if self._parquet is not None:
            return failed
        target = self.out_dir / FRAMES_CSV
        if not self._work.exists():
            kept = f"{target} holds the last checkpoint" if target.exists() else "no rows kept"
            return OutputWriteError(f"{failed} ({kept})")
        try:
            rows = _cut_to_last_row(self._work)
            commit(self._work, target)
        except OSError:
            return OutputWriteError(f"{failed} ({count_complete_rows(self._work)} rows kept in {self._work})")
        try:  # best effort: the summary of the rows kept (it may not fit either), counted from the file: rows
            # the writer had accepted into its buffer were lost with the failed flush
            self.acc = SummaryAccumulator()
            for record in read_frames_csv(target):
                self.acc.add(record)
            self.last_summary = self.summary(complete=False)
            atomic_write_json(self.out_dir / SUMMARY_JSON, self.last_summary)
        except (OSError, ValueError):
            pass
        return OutputWriteError(f"{failed} ({rows} rows kept in {target})")

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None and self._stopped_by is None:
            self._stopped_by = exc_type.__name__
        self.close(complete=exc_type is None and self._stopped_by is None)
