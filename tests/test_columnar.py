"""Parquet outputs: frames.parquet holds the same values as frames.csv (exactly, where CSV rounds), with the
documented types as pandas reads them; landmarks.parquet round-trips the face stage's arrays."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from dms.columnar import (
    FRAMES_PARQUET,
    LANDMARKS_PARQUET,
    LandmarksWriter,
    frames_schema,
    read_frames_parquet,
    read_landmarks,
)
from dms.config import load_config
from dms.errors import DmsError
from dms.outputs import RunWriter
from dms.records import COLUMNS, FrameRecord
from dms.session import SessionOptions, SourceSpec, run_session
from models.types import FrameResult

pa = pytest.importorskip("pyarrow")
pd = pytest.importorskip("pandas")

CLIP = Path(__file__).resolve().parents[1] / "sample_videos" / "bbaf2n.mpg"
# columns that depend on the wall clock or timing of a run, not on the video
TIMING = {"wall_time_s", "decode_ms", "face_ms", "features_ms", "estimate_ms", "latency_ms"}


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    cfg = load_config(None)
    csv_dir, pq_dir = tmp_path_factory.mktemp("csv"), tmp_path_factory.mktemp("pq")
    run_session(SourceSpec(path=CLIP), cfg, SessionOptions(out_dir=csv_dir, progress=False))
    pq = SessionOptions(out_dir=pq_dir, progress=False, frames_format="parquet", landmarks=True)
    run_session(SourceSpec(path=CLIP), cfg, pq)
    return csv_dir, pq_dir


def test_schema_follows_the_record() -> None:
    schema = frames_schema()
    assert schema.names == list(COLUMNS)
    assert schema.field("frame_index").type == pa.int64() and not schema.field("frame_index").nullable
    assert schema.field("face_present").type == pa.bool_()
    assert schema.field("reaction_time_s").type == pa.float64() and schema.field("reaction_time_s").nullable
    assert schema.field("unknown_reason").type == pa.string()


def test_parquet_equals_csv(runs: tuple[Path, Path]) -> None:
    csv_dir, pq_dir = runs
    assert not (pq_dir / "frames.csv").exists()
    records = read_frames_parquet(pq_dir / FRAMES_PARQUET)
    with (csv_dir / "frames.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(records) == len(rows) == 75
    for rec, row in zip(records, rows, strict=True):
        cells = rec.to_row()  # the CSV encoding of the exact Parquet values
        assert {k: v for k, v in cells.items() if k not in TIMING} == {k: v for k, v in row.items() if k not in TIMING}
    assert any(r.reaction_time_s is not None for r in records) and any(r.blink_active for r in records)
    # pandas sees real types: nullable floats as float64 with NaN, bools as bool
    df = pd.read_parquet(pq_dir / FRAMES_PARQUET)
    assert df["frame_index"].tolist() == list(range(75))
    assert str(df["face_present"].dtype) == "bool" and str(df["efv"].dtype) == "float64"


def test_landmarks_file_from_a_run(runs: tuple[Path, Path]) -> None:
    _, pq_dir = runs
    rows = list(read_landmarks(pq_dir / LANDMARKS_PARQUET))
    assert [r.frame_index for r in rows] == list(range(75))
    first = rows[0]
    assert first.face_present and first.landmarks_px is not None and first.box_xyxy_px is not None
    assert first.landmarks_px.shape[1] == 3 and first.landmarks_px.shape[0] >= 468
    x0, y0, x1, y1 = first.box_xyxy_px
    inside = (first.landmarks_px[:, 0] > x0 - 20) & (first.landmarks_px[:, 0] < x1 + 20)
    assert inside.mean() > 0.95 and 0 <= y0 < y1 <= 288  # the points lie on the face box of a 360x288 clip


def _face(rng: np.random.Generator, iris: bool) -> FrameResult:
    pts = rng.uniform(0, 640, size=(478, 3))
    return FrameResult(
        face_present=True,
        num_faces=1,
        box_xyxy=np.array([10.5, 20.25, 300.0, 310.75]),
        landmarks=pts,
        iris_px=rng.uniform(0, 640, size=(2, 2)) if iris else None,
    )


def _record(i: int) -> FrameRecord:
    vals = {c: None for c in COLUMNS}
    vals.update(
        frame_index=i, timestamp_s=i / 30, wall_time_s=0.0, face_present=True, num_faces=1, reaction_confidence=0.0
    )
    for c in ("eye_closed", "blink_active", "yawn_active", "long_closure_active", "looking_away", "calibrated"):
        vals[c] = False
    for c in ("decode_ms", "face_ms", "features_ms", "estimate_ms", "latency_ms"):
        vals[c] = 0.0
    return FrameRecord(**vals)  # type: ignore[arg-type]


def test_landmarks_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    faces = [_face(rng, True), FrameResult.no_face("no face detected"), _face(rng, False)]
    w = LandmarksWriter(tmp_path)
    for i, f in enumerate(faces):
        w.write(_record(i), f)
    assert not (tmp_path / LANDMARKS_PARQUET).exists()  # appears on close only
    w.close()
    back = list(read_landmarks(tmp_path / LANDMARKS_PARQUET))
    assert [r.face_present for r in back] == [True, False, True]
    for r, f in zip(back, faces, strict=True):
        if f.landmarks is None:
            assert r.landmarks_px is None and r.box_xyxy_px is None and r.iris_px is None
            continue
        np.testing.assert_array_equal(r.landmarks_px, f.landmarks.astype(np.float32))
        np.testing.assert_array_equal(r.box_xyxy_px, f.box_xyxy)
        if f.iris_px is None:
            assert r.iris_px is None
        else:
            np.testing.assert_array_equal(r.iris_px, f.iris_px.astype(np.float32))
    assert [p.name for p in tmp_path.iterdir()] == [LANDMARKS_PARQUET]  # no work file left


def test_interrupted_parquet_run_keeps_its_rows(tmp_path: Path) -> None:
    result = run_session(
        SourceSpec(path=CLIP),
        load_config(None),
        SessionOptions(out_dir=tmp_path, progress=False, frames_format="parquet", max_frames=9),
    )
    summary = result.summary
    assert summary is not None
    assert summary["complete"] is False and summary["frames_file"] == "frames.parquet"
    assert [r.frame_index for r in read_frames_parquet(tmp_path / FRAMES_PARQUET)] == list(range(9))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["events.json", FRAMES_PARQUET, "summary.json"]


def test_unknown_format_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(DmsError, match="unknown frames format 'xlsx'"):
        RunWriter(tmp_path, frames_format="xlsx")


def test_landmarks_file_of_the_flat_layout_still_reads(tmp_path: Path) -> None:
    """A landmarks.parquet written before the fixed-size points (landmarks/1: flat float lists) gives the same
    arrays."""
    import pyarrow.parquet as pq

    pts = np.arange(12, dtype=np.float32).reshape(4, 3)
    old = pa.schema(
        [
            pa.field("frame_index", pa.int64()),
            pa.field("timestamp_s", pa.float64()),
            pa.field("face_present", pa.bool_()),
            *(pa.field(f"box_{c}_px", pa.float64()) for c in ("x0", "y0", "x1", "y1")),
            pa.field("landmark_count", pa.int32()),
            pa.field("landmarks_px", pa.list_(pa.float32())),
            pa.field("iris_px", pa.list_(pa.float32())),
        ]
    )
    row = {"frame_index": 0, "timestamp_s": 0.0, "face_present": True, "box_x0_px": 1.0, "box_y0_px": 2.0}
    row |= {"box_x1_px": 3.0, "box_y1_px": 4.0, "landmark_count": 4, "landmarks_px": pts.reshape(-1).tolist()}
    row |= {"iris_px": [5.0, 6.0, 7.0, 8.0]}
    pq.write_table(pa.Table.from_pylist([row], schema=old), tmp_path / "old.parquet")
    (back,) = list(read_landmarks(tmp_path / "old.parquet"))
    np.testing.assert_array_equal(back.landmarks_px, pts)
    np.testing.assert_array_equal(back.iris_px, np.array([[5, 6], [7, 8]], np.float32))
