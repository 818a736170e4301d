"""Parquet outputs (pyarrow): the per-frame table as ``frames.parquet`` and the landmarks as ``landmarks.parquet``.

Both stream row groups into a hidden work file in the output folder while the run goes on (memory bounded by
one row group) and become visible under their final names when the run closes, by ``os.replace``: on any close,
complete or interrupted (Ctrl-C, SIGTERM, an error), so an interrupted run keeps every finished frame. Only a
process killed outright loses them (Parquet has no readable form before its footer); ``summary.json`` and
``events.json`` are checkpointed as usual. ``frames.csv`` is the format to choose when a crash must keep rows.

``frames.parquet`` has exactly the columns of ``frames.csv`` (:data:`dms.records.COLUMNS`) with real types:
int64 / float64 / bool / string, None as null. ``landmarks.parquet`` has one row per processed frame:
``frame_index`` int64, ``timestamp_s`` float64, ``face_present`` bool, ``box_x0_px, box_y0_px, box_x1_px,
box_y1_px`` float64 (null without a face), ``landmarks_px`` list<fixed_size_list<float32, 3>> (the face stage's N
landmarks as N rows of x, y, z in pixels; z is relative depth in the same scale; pandas/pyarrow give an N x 3
array per row), ``landmark_count`` int32 (N, 0 without a face), ``iris_px`` list<fixed_size_list<float32, 2>>
(x, y of the subject's right then left iris centre; empty when not refined). :func:`read_landmarks` turns a row
back into arrays. float32 keeps the points to ~1e-4 px at 4K.

Both files describe themselves: every column carries its ``unit`` (from the name: ``_s`` s, ``_ms`` ms, ``_deg``
deg, ``_px`` px, ``1`` for other numbers) and ``description`` (the record's field comment) as field metadata, and
the schema carries ``hmvfas.format`` (``frames/1``, ``landmarks/2``), ``hmvfas.version`` and the run's
``hmvfas.provenance`` (the JSON of summary.json's ``provenance`` block) as key-value metadata
(:func:`file_metadata` reads them back).
"""

from __future__ import annotations

import inspect
import io
import json
import os
import tokenize
import uuid
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from control.infra.provenance import hmvfas_version
from dms.errors import DmsError
from dms.records import FrameRecord
from models.types import FrameResult

FRAMES_PARQUET = "frames.parquet"
LANDMARKS_PARQUET = "landmarks.parquet"
FRAME_FORMATS: tuple[str, ...] = ("csv", "parquet")
ROW_GROUP_ROWS = 4096
FRAMES_FORMAT = "frames/1"
LANDMARKS_FORMAT = "landmarks/2"  # 2: landmarks_px and iris_px as lists of fixed-size points (1: flat lists)
_UNIT_SUFFIXES: tuple[tuple[str, str], ...] = (("_ms", "ms"), ("_s", "s"), ("_deg", "deg"), ("_px", "px"))
# frames.parquet descriptions of the FrameRecord fields that carry no comment of their own
RECORD_DOCS_FALLBACK: dict[str, str] = {
    "face_present": "the face stage found the driver's face in this frame",
    "efv_right": "eye feature value (eye aspect ratio) of the subject's right eye",
    "yaw_deg": "head yaw, deg (+ = nose towards image right)",
    "pitch_deg": "head pitch, deg (+ = nose up)",
    "roll_deg": "head roll, deg (+ = eye line clockwise in the image)",
    "eye_closed": "the eyes are closed in this frame (temporal state)",
    "blink_active": "a blink is in progress",
    "yawn_active": "a yawn is in progress",
    "long_closure_active": "a long eye closure is in progress",
    "looking_away": "head yaw or pitch beyond the look-away threshold from the driver's neutral head pose",
    "calibrated": "the driver's open-eye level and baselines are calibrated",
}
LANDMARK_DOCS: dict[str, str] = {
    "frame_index": "0-based decoded-frame index in the source",
    "timestamp_s": "source clock (container PTS / camera clock), s",
    "face_present": "the face stage found the driver's face",
    "box_x0_px": "face box, left edge, px (null without a face)",
    "box_y0_px": "face box, top edge, px",
    "box_x1_px": "face box, right edge, px",
    "box_y1_px": "face box, bottom edge, px",
    "landmark_count": "N, the landmarks of this row (0 without a face)",
    "landmarks_px": "N landmarks as (x, y, z) in pixels; z is relative depth in the same scale",
    "iris_px": "(x, y) of the subject's right then left iris centre, px; empty when the eyes were not refined",
}


def _pa() -> Any:
    try:
        # lazy: loads pyarrow (heavy, optional)
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:  # pragma: no cover - pyarrow is a dependency
        raise DmsError("Parquet output needs pyarrow (pip install pyarrow)") from exc
    return pa, pq


def column_unit(name: str, numeric: bool) -> str:
    """The unit of a column from its name's suffix; ``1`` for another number, empty for flags and text."""
    for suffix, unit in _UNIT_SUFFIXES:
        if name.endswith(suffix):
            return unit
    return "1" if numeric else ""


@lru_cache(maxsize=1)
def record_docs() -> dict[str, str]:
    """The trailing comment of each :class:`FrameRecord` field (its documentation, read from the source)."""
    try:
        source = inspect.getsource(FrameRecord)
    except (OSError, TypeError):  # no source shipped (a zipped or frozen install): no descriptions
        return {}
    docs: dict[str, str] = {}
    line_field: dict[int, str] = {}
    for line_no, line in enumerate(source.splitlines(), start=1):
        head = line.strip().split(":", 1)[0]
        if line.startswith("    ") and not line.startswith("     ") and head.isidentifier():
            line_field[line_no] = head
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT and tok.start[0] in line_field:
            docs[line_field[tok.start[0]]] = tok.string.lstrip("#").strip()
    return {**RECORD_DOCS_FALLBACK, **docs}


def _field(pa: Any, name: str, kind: Any, *, nullable: bool = True, doc: str = "") -> Any:
    numeric = pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_list(kind)
    meta = {"unit": column_unit(name, numeric), "description": doc}
    return pa.field(name, kind, nullable=nullable, metadata=meta)


def frames_schema() -> Any:
    """The Arrow schema of ``frames.parquet``, derived from :class:`FrameRecord`'s field types and comments."""
    pa, _ = _pa()
    kinds = {"bool": pa.bool_(), "bool | None": pa.bool_(), "int": pa.int64(), "str | None": pa.string()}
    docs = record_docs()
    return pa.schema(
        [
            _field(
                pa,
                f.name,
                kinds.get(str(f.type), pa.float64()),
                nullable=str(f.type).endswith("None"),
                doc=docs.get(f.name, ""),
            )
            for f in fields(FrameRecord)
        ]
    )


def landmarks_schema() -> Any:
    pa, _ = _pa()
    points3 = pa.list_(pa.list_(pa.float32(), 3))
    points2 = pa.list_(pa.list_(pa.float32(), 2))
    d = LANDMARK_DOCS
    return pa.schema(
        [
            _field(pa, "frame_index", pa.int64(), nullable=False, doc=d["frame_index"]),
            _field(pa, "timestamp_s", pa.float64(), nullable=False, doc=d["timestamp_s"]),
            _field(pa, "face_present", pa.bool_(), nullable=False, doc=d["face_present"]),
            *(_field(pa, f"box_{c}_px", pa.float64(), doc=d[f"box_{c}_px"]) for c in ("x0", "y0", "x1", "y1")),
            _field(pa, "landmark_count", pa.int32(), nullable=False, doc=d["landmark_count"]),
            _field(pa, "landmarks_px", points3, nullable=False, doc=d["landmarks_px"]),
            _field(pa, "iris_px", points2, nullable=False, doc=d["iris_px"]),
        ]
    )


def with_file_metadata(schema: Any, file_format: str, provenance: Mapping[str, Any] | None) -> Any:
    """``schema`` with the file's key-value metadata: format, hmvfas version, the run's provenance (JSON)."""
    meta = {"hmvfas.format": file_format, "hmvfas.version": hmvfas_version()}
    if provenance is not None:
        meta["hmvfas.provenance"] = json.dumps(provenance, default=str)
    return schema.with_metadata(meta)


def file_metadata(path: Path) -> dict[str, Any]:
    """A Parquet file's hmvfas metadata: ``format``, ``version``, ``provenance`` (a dict, None when absent) and
    ``columns`` ({name: {"unit", "description"}})."""
    _, pq = _pa()
    schema = pq.read_schema(str(path))
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    columns = {f.name: {k.decode(): v.decode() for k, v in (f.metadata or {}).items()} for f in schema}
    prov = meta.get("hmvfas.provenance")
    return {
        "format": meta.get("hmvfas.format"),
        "version": meta.get("hmvfas.version"),
        "provenance": json.loads(prov) if prov else None,
        "columns": columns,
    }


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
            self._writer.write_table(self.to_table(self._rows))
            self.rows_written += len(self._rows)
            self._rows = []

    def to_table(self, rows: list[dict[str, Any]]) -> Any:
        return self._pa.Table.from_pylist(rows, schema=self.schema)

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
    def __init__(self, out_dir: Path, provenance: Mapping[str, Any] | None = None) -> None:
        super().__init__(out_dir / FRAMES_PARQUET, with_file_metadata(frames_schema(), FRAMES_FORMAT, provenance))

    def write(self, record: FrameRecord) -> None:
        row = {f.name: getattr(record, f.name) for f in fields(record)}
        for k, v in row.items():
            if isinstance(v, float) and not np.isfinite(v):
                row[k] = None
        self.append(row)


class LandmarksWriter(_StreamingParquet):
    def __init__(self, out_dir: Path, provenance: Mapping[str, Any] | None = None) -> None:
        schema = with_file_metadata(landmarks_schema(), LANDMARKS_FORMAT, provenance)
        super().__init__(out_dir / LANDMARKS_PARQUET, schema)

    def write(self, record: FrameRecord, face: FrameResult) -> None:
        box = face.box_xyxy if face.face_present and face.box_xyxy is not None else None
        pts = face.landmarks if face.face_present and face.landmarks is not None else None
        iris = face.iris_px if face.face_present and face.iris_px is not None else None
        row: dict[str, Any] = {
            "frame_index": record.frame_index,
            "timestamp_s": record.timestamp_s,
            "face_present": bool(face.face_present),
            "landmark_count": 0 if pts is None else int(pts.shape[0]),
            "landmarks_px": _flat(pts),
            "iris_px": _flat(iris),
        }
        for i, c in enumerate(("x0", "y0", "x1", "y1")):
            row[f"box_{c}_px"] = None if box is None else float(box[i])
        self.append(row)

    def to_table(self, rows: list[dict[str, Any]]) -> Any:
        """The point columns built from the flat float32 buffers (no Python float per coordinate)."""
        pa = self._pa
        points = {"landmarks_px": 3, "iris_px": 2}
        arrays = []
        for f in self.schema:
            if f.name in points:
                flats = [r[f.name] for r in rows]
                sizes = np.cumsum([0, *(len(v) // points[f.name] for v in flats)], dtype=np.int32)
                values = pa.array(np.concatenate(flats) if flats else np.zeros(0, np.float32), type=pa.float32())
                inner = pa.FixedSizeListArray.from_arrays(values, points[f.name])
                arrays.append(pa.ListArray.from_arrays(pa.array(sizes, type=pa.int32()), inner, type=f.type))
            else:
                arrays.append(pa.array([r[f.name] for r in rows], type=f.type))
        return pa.Table.from_arrays(arrays, schema=self.schema)


def _flat(points: np.ndarray | None) -> np.ndarray:
    return np.zeros(0, np.float32) if points is None else np.asarray(points, dtype=np.float32).reshape(-1)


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
        pts, iris = row["landmarks_px"], row["iris_px"]  # nested (landmarks/2) or flat (/1): same arrays
        yield LandmarkRow(
            frame_index=int(row["frame_index"]),
            timestamp_s=float(row["timestamp_s"]),
            face_present=bool(row["face_present"]),
            box_xyxy_px=None if box[0] is None else np.asarray(box, dtype=np.float64),
            landmarks_px=np.asarray(pts, dtype=np.float32).reshape(n, 3) if n else None,
            iris_px=np.asarray(iris, dtype=np.float32).reshape(-1, 2) if iris else None,
        )


def read_frames_parquet(path: Path) -> list[FrameRecord]:
    """Parse a ``frames.parquet`` back into records (the inverse of :class:`FramesParquetWriter`)."""
    _, pq = _pa()
    return [FrameRecord(**row) for row in pq.read_table(str(path)).to_pylist()]
