"""Head-pose scoring against labelled images or frames: MAE, bias, correlation and the left/frontal/right confusion.

Labels: a CSV with a header naming ``image`` (a file name, matched to the records' ``image_name``) or ``frame``
(a 0-based frame index, matched to ``frame_index``), ``yaw_deg`` and optionally ``pitch_deg`` (degrees, in the
conventions of ``frames.csv``: yaw + = nose towards image right, i.e. the subject turns to their left; pitch + =
nose up). ``#`` lines are comments. Predictions: the pipeline's records (``frames.csv`` rows) for the same source.

Classes (``threshold_deg``, default 22.5: halfway between the 15 and 30 degree bins of a binned data set):
``right`` (the subject's right: yaw < -threshold), ``frontal`` (|yaw| <= threshold), ``left`` (yaw > threshold),
for labels and predictions alike. A label without a prediction (no face, or an undefined pose) is counted as
unscored: the errors, correlation and confusion are over the scored ones, and ``coverage`` says how many.
Balanced accuracy is the mean per-class recall over the classes that have labels.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dms.errors import DmsError

CLASSES = ("right", "frontal", "left")
DEFAULT_THRESHOLD_DEG = 22.5


@dataclass(frozen=True)
class PoseLabel:
    """One labelled image (``key`` its file name) or frame (``key`` its index as text)."""

    key: str
    yaw_deg: float
    pitch_deg: float | None = None


def read_labels(path: Path) -> tuple[str, list[PoseLabel]]:
    """(``image`` or ``frame``, labels) of a label CSV; DmsError (one line) on a bad file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DmsError(f"cannot read labels {path}: {exc}") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise DmsError(f"{path}: no labels")
    reader = csv.DictReader(lines)
    cols = [c.strip() for c in (reader.fieldnames or [])]
    key_col = "image" if "image" in cols else "frame" if "frame" in cols else None
    if key_col is None or "yaw_deg" not in cols:
        raise DmsError(f"{path}: the header must name image or frame, and yaw_deg (got {','.join(cols)})")
    labels: list[PoseLabel] = []
    for n, row in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in row.items()}
        key = row.get(key_col, "")
        if key_col == "frame":
            try:
                key = str(int(key))
            except ValueError:
                raise DmsError(f"{path} row {n}: frame must be a whole number, got {key!r}") from None
        elif not key:
            raise DmsError(f"{path} row {n}: empty image name")
        yaw = _angle(row.get("yaw_deg", ""), path, n, "yaw_deg")
        pitch_text = row.get("pitch_deg", "")
        pitch = _angle(pitch_text, path, n, "pitch_deg") if pitch_text else None
        labels.append(PoseLabel(Path(key).name if key_col == "image" else key, yaw, pitch))
    if not labels:
        raise DmsError(f"{path}: no labels")
    return key_col, labels


def _angle(text: str, path: Path, n: int, name: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise DmsError(f"{path} row {n}: {name} must be a number, got {text!r}") from None
    if not math.isfinite(v) or abs(v) > 180.0:
        raise DmsError(f"{path} row {n}: {name} must be in [-180, 180], got {text}")
    return v


def pose_class(yaw_deg: float, threshold_deg: float) -> str:
    """right (yaw < -threshold), frontal or left (yaw > threshold)."""
    return "right" if yaw_deg < -threshold_deg else "left" if yaw_deg > threshold_deg else "frontal"


@dataclass(frozen=True)
class AngleScore:
    """Errors of one angle over the scored labels (deg)."""

    n: int
    mae_deg: float
    bias_deg: float  # mean(predicted - labelled)
    rmse_deg: float
    correlation: float  # Pearson r (NaN when either side is constant)
    by_label: dict[str, dict[str, float]] = field(default_factory=dict)  # label value -> n, mae, mean predicted


@dataclass(frozen=True)
class HeadPoseScore:
    labelled: int
    scored: int
    coverage: float
    threshold_deg: float
    column: str
    yaw: AngleScore
    pitch: AngleScore | None
    confusion: dict[str, dict[str, int]]  # labelled class -> predicted class -> count
    recall: dict[str, float]
    balanced_accuracy: float
    unscored: list[str]


def _angle_score(labels: np.ndarray, preds: np.ndarray) -> AngleScore:
    err = preds - labels
    n = int(err.size)
    if n == 0:
        return AngleScore(0, math.nan, math.nan, math.nan, math.nan)
    corr = math.nan
    if n >= 2 and float(np.std(labels)) > 0.0 and float(np.std(preds)) > 0.0:
        corr = float(np.corrcoef(labels, preds)[0, 1])
    by: dict[str, dict[str, float]] = {}
    for value in sorted(set(labels.tolist())):
        sel = labels == value
        by[f"{value:g}"] = {
            "n": int(sel.sum()),
            "mae_deg": float(np.abs(err[sel]).mean()),
            "mean_predicted_deg": float(preds[sel].mean()),
        }
    return AngleScore(
        n,
        float(np.abs(err).mean()),
        float(err.mean()),
        float(np.sqrt((err * err).mean())),
        corr,
        by,
    )


def score_head_pose(
    labels: Sequence[PoseLabel],
    predictions: Mapping[str, tuple[float | None, float | None]],
    threshold_deg: float = DEFAULT_THRESHOLD_DEG,
    column: str = "yaw_deg",
) -> HeadPoseScore:
    """Score ``predictions`` (key -> (yaw, pitch), None = unknown) against ``labels``."""
    if not threshold_deg >= 0.0:
        raise DmsError(f"threshold must be >= 0 deg, got {threshold_deg}")
    ly: list[float] = []
    py: list[float] = []
    lp: list[float] = []
    pp: list[float] = []
    unscored: list[str] = []
    confusion = {a: dict.fromkeys(CLASSES, 0) for a in CLASSES}
    for lab in labels:
        yaw, pitch = predictions.get(lab.key, (None, None))
        if yaw is None or not math.isfinite(yaw):
            unscored.append(lab.key)
            continue
        ly.append(lab.yaw_deg)
        py.append(yaw)
        confusion[pose_class(lab.yaw_deg, threshold_deg)][pose_class(yaw, threshold_deg)] += 1
        if lab.pitch_deg is not None and pitch is not None and math.isfinite(pitch):
            lp.append(lab.pitch_deg)
            pp.append(pitch)
    recall: dict[str, float] = {}
    for c in CLASSES:
        total = sum(confusion[c].values())
        if total:
            recall[c] = confusion[c][c] / total
    has_pitch = any(lab.pitch_deg is not None for lab in labels)
    return HeadPoseScore(
        labelled=len(labels),
        scored=len(ly),
        coverage=len(ly) / len(labels) if labels else math.nan,
        threshold_deg=threshold_deg,
        column=column,
        yaw=_angle_score(np.asarray(ly), np.asarray(py)),
        pitch=_angle_score(np.asarray(lp), np.asarray(pp)) if has_pitch else None,
        confusion=confusion,
        recall=recall,
        balanced_accuracy=float(np.mean(list(recall.values()))) if recall else math.nan,
        unscored=unscored,
    )


def predictions_from_rows(
    rows: Iterable[Mapping[str, Any]], key_col: str, column: str
) -> dict[str, tuple[float | None, float | None]]:
    """key -> (yaw, pitch) from ``frames.csv`` rows (dicts of text or FrameRecord fields); the pitch column is
    ``column`` with yaw replaced by pitch."""
    pitch_col = column.replace("yaw", "pitch")
    out: dict[str, tuple[float | None, float | None]] = {}
    for row in rows:
        key = row.get("image_name") if key_col == "image" else row.get("frame_index")
        if key is None or key == "":
            continue
        out[str(key)] = (_num(row.get(column)), _num(row.get(pitch_col)))
    return out


def _num(v: object) -> float | None:
    if v is None or v == "":
        return None
    try:
        x = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def score_json(score: HeadPoseScore) -> dict[str, Any]:
    """The score as JSON-safe data (NaN as null)."""

    def angle(a: AngleScore | None) -> dict[str, Any] | None:
        if a is None:
            return None
        return {
            "n": a.n,
            "mae_deg": a.mae_deg,
            "bias_deg": a.bias_deg,
            "rmse_deg": a.rmse_deg,
            "correlation": a.correlation,
            "by_label": a.by_label,
        }

    out: dict[str, Any] = _clean(
        {
            "labelled": score.labelled,
            "scored": score.scored,
            "coverage": score.coverage,
            "column": score.column,
            "threshold_deg": score.threshold_deg,
            "yaw": angle(score.yaw),
            "pitch": angle(score.pitch),
            "confusion": score.confusion,
            "recall": score.recall,
            "balanced_accuracy": score.balanced_accuracy,
            "unscored": score.unscored,
        }
    )
    return out


def score_text(score: HeadPoseScore) -> str:
    """A short report: coverage, yaw (and pitch) errors, per-label means, the confusion."""

    def f(v: float) -> str:
        return "n/a" if not math.isfinite(v) else f"{v:.2f}"

    lines = [
        f"head pose ({score.column}): {score.scored}/{score.labelled} labels scored (coverage {f(score.coverage)})",
    ]
    for name, a in (("yaw", score.yaw), ("pitch", score.pitch)):
        if a is None:
            continue
        lines.append(
            f"{name}: MAE {f(a.mae_deg)} deg, bias {f(a.bias_deg)} deg, RMSE {f(a.rmse_deg)} deg, "
            f"r {f(a.correlation)} (n {a.n})"
        )
        for value, d in a.by_label.items():
            lines.append(
                f"  label {value:>6} deg: n {int(d['n']):4d}  MAE {f(d['mae_deg'])}  mean predicted "
                f"{f(d['mean_predicted_deg'])}"
            )
    lines.append(f"classes at +-{score.threshold_deg:g} deg (rows labelled, columns predicted):")
    lines.append("           " + "".join(f"{c:>9}" for c in CLASSES) + "   recall")
    for c in CLASSES:
        rec = score.recall.get(c, math.nan)
        lines.append(f"  {c:<8} " + "".join(f"{score.confusion[c][p]:9d}" for p in CLASSES) + f"   {f(rec)}")
    lines.append(f"balanced accuracy: {f(score.balanced_accuracy)}")
    if score.unscored:
        shown = ", ".join(score.unscored[:5]) + (" ..." if len(score.unscored) > 5 else "")
        lines.append(f"unscored (no face or no pose): {len(score.unscored)}: {shown}")
    return "\n".join(lines)
