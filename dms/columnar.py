"""Parquet outputs (pyarrow): the per-frame table as ``frames.parquet`` and the landmarks as ``landmarks.parquet``.

Both stream row groups into a hidden work file in the output folder while the run goes on (memory bounded by
one row group) and become visible under their final names when the run closes, by ``os.replace``: on any close,
complete or interrupted (Ctrl-C, SIGTERM, an error), so an interrupted run keeps every finished frame. Only a
process killed outright loses them (Parquet has no readable form before its footer); ``summary.json`` and
``events.json`` are checkpointed as usual. ``frames.csv`` is the format to choose when a crash must keep rows.

``frames.parquet`` has exactly the columns of ``frames.csv`` (:data:`dms.records.COLUMNS`) with real types:
int64 / float64 / bool / string, None as null. ``landmarks.parquet`` has one row per processed frame:
``frame_index`` int64, ``timestamp_s`` float64, ``face_present`` bool, ``box_x0_px, box_y0_px, box_x1_px,
box_y1_px`` float64 (null without a face), ``landmarks_px`` list<float32> (the face stage's N landmarks flattened
row by row as x, y, z in pixels; z is relative depth in the same scale), ``landmark_count`` int32 (N, 0 without a
face), ``iris_px`` list<float32> (x, y of the subject's right then left iris centre; empty when not refined).
:func:`read_landmarks` turns a row back into arrays. float32 keeps the points to ~1e-4 px at 4K.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from dms.errors import DmsError
from dms.records import FrameRecord
from models.types import FrameResult

FRAMES_PARQUET = "frames.parquet"
LANDMARKS_PARQUET = "landmarks.parquet"
FRAME_FORMATS: tuple[str, ...] = ("csv", "parquet")
ROW_GROUP_ROWS = 4096


def _pa() -> Any:
    try:
        # lazy: loads pyarrow (heavy, optional)
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - pyarrow is a dependency
        raise DmsError("Parquet output needs pyarrow (pip install pyarrow)") from exc
    return pa, pq


def frames_schema() -> Any:
    """The Arrow schema of ``frames.parquet``, derived from :class:`FrameRecord`'s field types."""
    pa, _ = _pa()
    kinds = {"bool": pa.bool_(), "bool | None": pa.bool_(), "int": pa.int64(), "str | None": pa.string()}
    return pa.schema(
        [
            pa.field(f.name, kinds.get(str(f.type), pa.float64()), nullable=str(f.type).endswith("None"))
            for f in fields(FrameRecord)
        ]
    )


def landmarks_schema() -> Any:
    pa, _ = _pa()
    return pa.schema(
        [
            pa.field("frame_index", pa.int64(), nullable=False),
            pa.field("timestamp_s", pa.float64(), nullable=False),
            pa.field("face_present", pa.bool_(), nullable=False),
            *(pa.field(f"box_{c}_px", pa.float64()) for c in ("x0", "y0", "x1", "y1")),
            pa.field("landmark_count", pa.int32(), nullable=False),
            pa.field("landmarks_px", pa.list_(pa.float32()), nullable=False),
            pa.field("iris_px", pa.list_(pa.float32()), nullable=False),
        ]
    )


class _StreamingParquet:
    """Row groups appended to a hidden work file; ``close()`` renames it to ``path``."""

    def __init__(self, path: Path, schema: Any) -> None:
        pa, pq = _pa()
        self._pa, self.path, self.schema = pa, path, schema
        self._work = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.work")
        self._writer = pq.ParquetWriter(str(self._work), schema, compression="zstd")
        self._rows: list[dict[str, Any]] = []
        self.rows_written = 0
        self._closed = False

    def append(self, row: dict[str, Any]) -> None:
        self._rows.append(row)
        if len(self._rows) >= ROW_GROUP_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._rows:
            self._writer.write_table(self._pa.Table.from_pylist(self._rows, schema=self.schema))
            self.rows_written += len(self._rows)
            self._rows = []

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            self._writer.close()
            os.replace(self._work, self.path)
        except BaseException:
            self._work.unlink(missing_ok=True)
            raise


class FramesParquetWriter(_StreamingParquet):
    def __init__(self, out_dir: Path) -> None:
        super().__init__(out_dir / FRAMES_PARQUET, frames_schema())

    def write(self, record: FrameRecord) -> None:
        row = {f.name: getattr(record, f.name) for f in fields(record)}
        for k, v in row.items():
            if isinstance(v, float) and not np.isfinite(v):
                row[k] = None
        self.append(row)


class LandmarksWriter(_StreamingParquet):
    def __init__(self, out_dir: Path) -> None:
        super().__init__(out_dir / LANDMARKS_PARQUET, landmarks_schema())

    def write(self, record: FrameRecord, face: FrameResult) -> None:
        box = face.box_xyxy if face.face_present and face.box_xyxy is not None else None
        pts = face.landmarks if face.face_present and face.landmarks is not None else None
        iris = face.iris_px if face.face_present and face.iris_px is not None else None
        row: dict[str, Any] = {
            "frame_index": record.frame_index,
            "timestamp_s": record.timestamp_s,
            "face_present": bool(face.face_present),
            "landmark_count": 0 if pts is None else int(pts.shape[0]),
            "landmarks_px": [] if pts is None else np.asarray(pts, dtype=np.float32).reshape(-1),
            "iris_px": [] if iris is None else np.asarray(iris, dtype=np.float32).reshape(-1),
        }
        for i, c in enumerate(("x0", "y0", "x1", "y1")):
            row[f"box_{c}_px"] = None if box is None else float(box[i])
        self.append(row)


@dataclass(frozen=True)
class LandmarkRow:
    """One row of ``landmarks.parquet`` as arrays: ``landmarks_px`` (N, 3), ``iris_px`` (2, 2) or None."""

    frame_index: int
    timestamp_s: float
    face_present: bool
    box_xyxy_px: np.ndarray | None
    landmarks_px: np.ndarray | None
    iris_px: np.ndarray | None


def read_landmarks(path: Path) -> Iterator[LandmarkRow]:
    """Rows of a ``landmarks.parquet`` in frame order."""
    _, pq = _pa()
    table = pq.read_table(str(path))
    for row in table.to_pylist():
        n = int(row["landmark_count"])
        box = [row[f"box_{c}_px"] for c in ("x0", "y0", "x1", "y1")]
        yield LandmarkRow(
            frame_index=int(row["frame_index"]),
            timestamp_s=float(row["timestamp_s"]),
            face_present=bool(row["face_present"]),
            box_xyxy_px=None if box[0] is None else np.asarray(box, dtype=np.float64),
            landmarks_px=np.asarray(row["landmarks_px"], dtype=np.float32).reshape(n, 3) if n else None,
            iris_px=np.asarray(row["iris_px"], dtype=np.float32).reshape(-1, 2) if row["iris_px"] else None,
        )


def read_frames_parquet(path: Path) -> list[FrameRecord]:
    """Parse a ``frames.parquet`` back into records (the inverse of :class:`FramesParquetWriter`)."""
    _, pq = _pa()
    return [FrameRecord(**row) for row in pq.read_table(str(path)).to_pylist()]
