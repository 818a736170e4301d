"""The calibrated driver as a file: what a restarted vision process needs to trust its first estimates.

A :class:`DriverSnapshot` is the part of one driver's state that takes seconds of video to learn and does not
change from one frame to the next: the calibration baselines (:class:`dms.state.calibration.Baselines`: open-eye
EFV level, MFV, H_F), the drift-tracked open-eye level and the adapted closed-eye ratio of the eye detector, and
the driver's neutral (road-facing) head pose and gaze (:class:`dms.state.attention.NeutralPose`: the look-away
detector measures the head against it, and the road zone is centred on its gaze, once it is calibrated).
Windows (PERCLOS, blinks, yawns, glances), episodes in progress and the awareness budget are not in it: they
describe the last seconds, and a restarted process starts them again from its first frame.

``hmvfas run`` gives each vision process one path in the run's private folder: the process writes the snapshot
there (atomically, :func:`write_snapshot`) once the driver is calibrated and again every few seconds, and a
restarted process reads it (:func:`read_snapshot`) before its first frame, so it publishes R as soon as it sees
the face again instead of recalibrating for ``calibration_s``.

The file is JSON ``{"kind": "driver_snapshot", "version": 1, ...}`` (:meth:`DriverSnapshot.to_dict`). Reading
validates every field (:meth:`DriverSnapshot.from_dict`): exact key set, finite numbers in their ranges, the
version; anything else is a :class:`SnapshotError` with one line saying why, and the caller recalibrates.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from control.infra.atomic import atomic_write
from dms.errors import DmsError
from dms.state.attention import NeutralPose
from dms.state.calibration import Baselines

SNAPSHOT_KIND = "driver_snapshot"
# bump when a field changes meaning; an older file is then recalibrated, not misread (2: no separate calibration
# head pose, the look-away detector's reference is the neutral pose)
SNAPSHOT_VERSION = 2
MAX_SNAPSHOT_BYTES = 64 * 1024


class SnapshotError(DmsError):
    """A snapshot file that cannot be used (missing, unreadable, corrupt, another version): one line."""


@dataclass(frozen=True)
class DriverSnapshot:
    """One calibrated driver (see the module docstring). Angles in degrees, EFV and MFV as the features."""

    calibration_open_level: float  # open-eye EFV level from the calibration period (> 0)
    mfv_baseline: float  # median MFV of the calibration period
    h_f_baseline: float  # median H_F of the calibration period
    eye_open_level: float  # the eye detector's drift-tracked open-eye EFV level (> 0)
    closed_ratio: float  # EFV / open level of a fully closed eye, adapted to the driver (0..1)
    neutral: NeutralPose  # road-facing head pose and gaze (restored when it is calibrated)
    saved_at_wall_s: float  # time.time() when it was taken
    version: int = SNAPSHOT_VERSION

    @property
    def baselines(self) -> Baselines:
        """The calibration baselines as :class:`DriverMonitor` uses them."""
        return Baselines(
            open_level=self.calibration_open_level,
            mfv=self.mfv_baseline,
            h_f=self.h_f_baseline,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": SNAPSHOT_KIND,
            "version": self.version,
            "calibration_open_level": self.calibration_open_level,
            "mfv_baseline": self.mfv_baseline,
            "h_f_baseline": self.h_f_baseline,
            "eye_open_level": self.eye_open_level,
            "closed_ratio": self.closed_ratio,
            "neutral": self.neutral.to_dict(),
            "saved_at_wall_s": self.saved_at_wall_s,
        }

    @classmethod
    def from_dict(cls, obj: object) -> DriverSnapshot:
        """A validated snapshot; SnapshotError naming the first problem."""
        if not isinstance(obj, Mapping):
            raise SnapshotError("not a JSON object")
        if obj.get("kind") != SNAPSHOT_KIND:
            raise SnapshotError(f"kind {obj.get('kind')!r}, expected {SNAPSHOT_KIND!r}")
        version = obj.get("version")
        if version != SNAPSHOT_VERSION or isinstance(version, bool):
            raise SnapshotError(f"version {version!r}, this program reads version {SNAPSHOT_VERSION}")
        _keys(obj, _TOP_KEYS, "")
        neutral_obj = obj["neutral"]
        if not isinstance(neutral_obj, Mapping):
            raise SnapshotError("neutral must be an object")
        try:
            neutral = NeutralPose.from_dict(neutral_obj)
        except ValueError as exc:
            raise SnapshotError(str(exc)) from None
        return cls(
            calibration_open_level=_number(obj, "calibration_open_level", lo=0.0, lo_open=True),
            mfv_baseline=_number(obj, "mfv_baseline"),
            h_f_baseline=_number(obj, "h_f_baseline"),
            eye_open_level=_number(obj, "eye_open_level", lo=0.0, lo_open=True),
            closed_ratio=_number(obj, "closed_ratio", lo=0.0, hi=1.0, lo_open=True, hi_open=True),
            neutral=neutral,
            saved_at_wall_s=_number(obj, "saved_at_wall_s", lo=0.0),
        )


_TOP_KEYS = (
    "kind",
    "version",
    "calibration_open_level",
    "mfv_baseline",
    "h_f_baseline",
    "eye_open_level",
    "closed_ratio",
    "neutral",
    "saved_at_wall_s",
)


def _keys(obj: Mapping[str, Any], keys: tuple[str, ...], prefix: str) -> None:
    extra = sorted(str(k) for k in set(obj) - set(keys))
    if extra:
        raise SnapshotError(f"unknown field {prefix}{extra[0]}")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise SnapshotError(f"missing field {prefix}{missing[0]}")


def _number(
    obj: Mapping[str, Any],
    key: str,
    prefix: str = "",
    lo: float = -math.inf,
    hi: float = math.inf,
    lo_open: bool = False,
    hi_open: bool = False,
) -> float:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(float(v)):
        raise SnapshotError(f"{prefix}{key} must be a finite number, got {v!r}"[:120])
    x = float(v)
    if x < lo or x > hi or (lo_open and x == lo) or (hi_open and x == hi):
        lb, hb = "(" if lo_open else "[", ")" if hi_open else "]"
        raise SnapshotError(f"{prefix}{key}={x:g} outside {lb}{lo:g}, {hi:g}{hb}")
    return x


def write_snapshot(path: str | Path, snapshot: DriverSnapshot) -> Path:
    """Write ``snapshot`` to ``path`` atomically (a reader sees the old file or the new one)."""
    return atomic_write(path, json.dumps(snapshot.to_dict(), allow_nan=False, indent=1) + "\n")


def read_snapshot(path: str | Path) -> DriverSnapshot:
    """The snapshot at ``path``; SnapshotError (one line) when it is missing, unreadable, corrupt or old."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_SNAPSHOT_BYTES + 1)
    except FileNotFoundError:
        raise SnapshotError(f"no snapshot at {p}") from None
    except OSError as exc:
        raise SnapshotError(f"cannot read {p}: {exc.strerror or exc}") from None
    if len(data) > MAX_SNAPSHOT_BYTES:
        raise SnapshotError(f"{p}: larger than {MAX_SNAPSHOT_BYTES} bytes")

    def _no_constants(token: str) -> float:
        raise SnapshotError(f"{p}: JSON literal {token} is not allowed")

    try:
        obj = json.loads(data.decode("utf-8"), parse_constant=_no_constants)
    except SnapshotError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SnapshotError(f"{p}: not JSON ({str(exc)[:60]})") from None
    try:
        return DriverSnapshot.from_dict(obj)
    except SnapshotError as exc:
        raise SnapshotError(f"{p}: {exc}") from None
