"""Shared helpers for the recording tests: synthetic records on real sample frames, and read-back."""

from __future__ import annotations

import math
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from bridge.recording.sinks import rerun_binary
from bridge.schema import ControlStateMsg
from dms.records import FrameRecord
from models.types import FrameResult
from tests.data_paths import SAMPLES

SAMPLE_VIDEO = SAMPLES / "bbaf2n.mpg"
NO_FACE_FRAMES = frozenset(range(30, 35))
UNKNOWN_R_FRAMES = frozenset(range(10))


def sample_frames(n: int) -> list[np.ndarray]:
    """The first ``n`` frames (BGR) of the bundled GRID sample clip."""
    cap = cv2.VideoCapture(str(SAMPLE_VIDEO))
    frames = []
    while len(frames) < n:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    assert len(frames) == n, f"{SAMPLE_VIDEO} has fewer than {n} frames"
    return frames


def face_box(i: int, w: int, h: int) -> np.ndarray:
    """A face box that moves slowly over the frame (px, x0 y0 x1 y1)."""
    dx = 10.0 * math.sin(i / 7.0)
    return np.array([0.35 * w + dx, 0.15 * h, 0.65 * w + dx, 0.65 * h])


def synthetic_face(i: int, w: int, h: int) -> FrameResult:
    if i in NO_FACE_FRAMES:
        return FrameResult.no_face("no face detected")
    box = face_box(i, w, h)
    rng = np.random.default_rng(i)
    lm = np.column_stack([rng.uniform(box[0], box[2], 468), rng.uniform(box[1], box[3], 468),
                          rng.normal(0, 5, 468)])
    return FrameResult(face_present=True, num_faces=1, box_xyxy=box, detector_score=0.9,
                       presence_score=0.95, landmarks=lm, detector_ran=i % 5 == 0)


def synthetic_record(i: int, t0_wall: float, fps: float = 25.0) -> FrameRecord:
    present = i not in NO_FACE_FRAMES
    r_known = present and i not in UNKNOWN_R_FRAMES
    f = (lambda v: v if present else None)  # noqa: E731
    return FrameRecord(
        frame_index=i, timestamp_s=i / fps, wall_time_s=t0_wall + i / fps, face_present=present,
        num_faces=int(present), detector_score=0.9 if present else None, presence_score=f(0.95),
        efv_left=f(0.30 + 0.02 * math.sin(i / 3)), efv_right=f(0.31 + 0.02 * math.cos(i / 3)),
        efv=f(0.305 + 0.05 * math.sin(i / 5)), mfv=f(0.1 + 0.01 * i), h_f=f(1.0 + 0.1 * math.cos(i / 4)),
        yaw_deg=f(2.0), pitch_deg=f(-1.0), roll_deg=f(0.5), perclos=f(min(1.0, 0.01 * i)),
        eye_closed=i % 17 == 0, blink_active=i % 17 == 0, yawn_active=False, long_closure_active=False,
        looking_away=False, calibrated=i >= 10,
        reaction_time_s=(0.8 + 0.01 * i) if r_known else None, reaction_confidence=0.9 if r_known else 0.0,
        unknown_reason=None if r_known else ("no_face" if not present else "calibrating"),
        unknown_detail=None if r_known else ("no face" if not present else "calibrating (50 %)"),
        decode_ms=1.0, face_ms=20.0 + i % 3, features_ms=0.5, estimate_ms=0.2, latency_ms=25.0 + i % 3,
    )


def synthetic_control(k: int, t0_wall: float, dt_s: float = 0.04, failsafe_from: int = 50) -> ControlStateMsg:
    mode = "failsafe" if k >= failsafe_from else "normal"
    return ControlStateMsg(
        vehicle="car1", seq=k, sim_time_s=k * dt_s, wall_time_s=t0_wall + k * dt_s,
        reaction_time_s=None if mode == "failsafe" else 1.0, eta=1.0 if mode == "failsafe" else 0.4,
        a_driver_mps2=0.1 * math.sin(k / 10), a_machine_mps2=0.2, a_applied_mps2=0.15 + 0.001 * k,
        a_mps2=0.14 + 0.001 * k, speed_mps=20.0 + 0.01 * k, lead_speed_mps=21.0, gap_m=30.0 - 0.02 * k,
        desired_gap_m=28.0 + 0.01 * k, e1_m=2.0 - 0.01 * k, e2_mps=1.0,
        gains={"xi1": 1.0 + 0.01 * k, "xi2": 0.5}, mode=mode,
        reason="estimate stale" if mode == "failsafe" else None, estimate_age_s=0.02 * (k % 5),
    )


@contextmanager
def open_dataset(*paths: Path) -> Iterator[Any]:
    """The recordings as one catalog dataset (rerun-sdk[catalog], local server on a free port)."""
    import rerun as rr

    with rr.server.Server(datasets={"rec": [str(p) for p in paths]}) as srv:
        yield srv.client().get_dataset("rec")


def table(ds: Any, contents: list[str], index: str) -> Any:
    """pandas DataFrame of ``contents`` on timeline ``index`` (one row per time point with data)."""
    return ds.filter_contents(contents).reader(index=index).to_pandas()


def rrd_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([rerun_binary(), "rrd", *args], capture_output=True, text=True, timeout=120,
                          env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})


def printed_entities(path: Path) -> set[str]:
    """Entity paths listed by ``rerun rrd print``."""
    out = rrd_cli("print", str(path))
    assert out.returncode == 0, out.stderr
    ents = set()
    for line in out.stdout.splitlines():
        if " - /" in line and "Chunk(" in line:
            ents.add(line.split(" - ")[1].strip())
    return ents


def texts_of(column: Any) -> list[str]:
    """The TextLog texts of a dataframe column, skipping rows without one (NaN/None)."""
    return [str(np.asarray(c).reshape(-1)[0]) for c in column
            if c is not None and not (isinstance(c, float) and math.isnan(c))]


def scalar(cell: Any) -> float:
    """The value of a Scalars cell ([v] list/array) or NaN when the row has none."""
    if cell is None or (isinstance(cell, float) and math.isnan(cell)):
        return math.nan
    return float(np.asarray(cell).reshape(-1)[0])
