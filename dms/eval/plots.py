"""One PNG per evaluated clip: the eye signal with the closed threshold above, labelled and detected events
below (matches joined, misses and extra detections marked, the part outside the annotated span greyed).
Files are written atomically (a temporary file in the same folder, then ``os.replace``)."""

from __future__ import annotations

import io
import os
import uuid
from pathlib import Path

import numpy as np

from dms.errors import DmsError
from dms.eval.blinks import ClipScore, ClipTrace

LABEL_COLOUR = "#2ca02c"
DETECT_COLOUR = "#ff7f0e"
ERROR_COLOUR = "#d62728"


def plot_name(score: ClipScore) -> str:
    return f"{Path(score.name).stem}.png"


def render_clip(trace: ClipTrace, score: ClipScore) -> bytes:
    """The PNG of one clip (see the module docstring).

    Long because: one figure drawn top to bottom (the EFV panel, then the labelled/detected lanes with their
    match lines); the pieces share the axes, the time scale and the colours and are not used apart."""
    import matplotlib  # lazy: heavy, optional (and the Agg backend must be chosen before pyplot loads)

    matplotlib.use("Agg")
    # lazy: heavy, optional
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fps = trace.fps
    t = np.arange(trace.video_frames) / fps
    fig, (ax, ev) = plt.subplots(
        2, 1, figsize=(13, 5.2), sharex=True, gridspec_kw={"height_ratios": [3, 1.4], "hspace": 0.06}
    )
    try:
        ax.plot(t, trace.efv_left, color="#1f77b4", lw=0.9, alpha=0.8, label="EFV left eye")
        ax.plot(t, trace.efv_right, color="#9467bd", lw=0.9, alpha=0.8, label="EFV right eye")
        ax.plot(t, trace.efv, color="black", lw=1.8, label="EFV (combined)")
        ax.plot(t, trace.closed_threshold, color=ERROR_COLOUR, lw=1.2, ls="--", label="closed threshold")
        span = score.labels.span
        x0, x1 = span.first_frame / fps, (span.last_frame + 1) / fps
        end = trace.video_frames / fps
        for a in (ax, ev):
            if x0 > 0:
                a.axvspan(0, x0, color="0.85", zorder=0)
            if x1 < end:
                a.axvspan(x1, end, color="0.85", zorder=0)
        for iv in score.labelled:
            ax.axvspan(iv.onset_frame / fps, (iv.last_frame + 1) / fps, color=LABEL_COLOUR, alpha=0.15, lw=0)
        ax.set_ylabel("EFV (eye aspect ratio)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8, frameon=False)
        ax.grid(alpha=0.3)
        ax.set_title(
            f"{score.name}   P {score.precision:.3f}  R {score.recall:.3f}  F1 {score.f1:.3f}   "
            f"labelled {score.true_events}, detected {score.scored_detections}, matched {score.matched}"
            + (
                f", not scored (outside span) {len(score.match.excluded_detected)}"
                if score.match.excluded_detected
                else ""
            ),
            fontsize=10,
        )

        y_lab, y_det, h = 1.0, 0.0, 0.6
        missed = set(score.match.unmatched_labelled)
        extra = set(score.match.unmatched_detected)
        excluded = set(score.match.excluded_detected)
        for j, iv in enumerate(score.labelled):
            a, w = iv.onset_frame / fps, (iv.last_frame - iv.onset_frame + 1) / fps
            ev.add_patch(
                Rectangle(
                    (a, y_lab - h / 2),
                    w,
                    h,
                    facecolor=LABEL_COLOUR,
                    alpha=0.75,
                    edgecolor=ERROR_COLOUR if j in missed else "none",
                    lw=2.5 if j in missed else 0,
                )
            )
            if j in missed:
                ev.text(
                    a + w / 2, y_lab + h / 2 + 0.08, "missed", ha="center", va="bottom", fontsize=8, color=ERROR_COLOUR
                )
        for i, iv in enumerate(score.detected):
            a, w = iv.onset_frame / fps, (iv.last_frame - iv.onset_frame + 1) / fps
            colour = "0.55" if i in excluded else DETECT_COLOUR
            ev.add_patch(
                Rectangle(
                    (a, y_det - h / 2),
                    w,
                    h,
                    facecolor=colour,
                    alpha=0.8,
                    edgecolor=ERROR_COLOUR if i in extra else "none",
                    lw=2.5 if i in extra else 0,
                    hatch="//" if i in excluded else None,
                )
            )
            if i in extra:
                ev.text(a + w / 2, y_det - h / 2 - 0.08, "extra", ha="center", va="top", fontsize=8, color=ERROR_COLOUR)
            elif i in excluded:
                ev.text(a + w / 2, y_det - h / 2 - 0.08, "not scored", ha="center", va="top", fontsize=7, color="0.35")
            if iv.kind != "blink":
                ev.text(a + w / 2, y_det, iv.kind.replace("_", " "), ha="center", va="center", fontsize=6.5)
        for j, i in score.match.pairs:
            lab, det = score.labelled[j], score.detected[i]
            xl = (lab.onset_frame + lab.last_frame + 1) / 2 / fps
            xd = (det.onset_frame + det.last_frame + 1) / 2 / fps
            ev.plot([xl, xd], [y_lab - h / 2, y_det + h / 2], color="0.2", lw=1.2)
        ev.set_ylim(-0.9, 1.9)
        ev.set_yticks([y_det, y_lab], ["detected", "labelled"])
        ev.set_xlim(-0.01 * end, 1.02 * end)
        ev.set_xlabel(f"t [s]   (frame = round(t x {fps:.2f}); grey: outside the annotated span, not scored)")
        ev.grid(axis="x", alpha=0.3)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    finally:
        plt.close(fig)
    return buf.getvalue()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with tmp.open("xb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_plot(out_dir: Path, trace: ClipTrace, score: ClipScore, name: str | None = None) -> Path:
    """Render one clip into ``out_dir/name`` (default ``<clip stem>.png``), atomically; returns the path."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DmsError(f"cannot create plot folder {out_dir}: {exc.strerror or exc}") from exc
    path = out_dir / (name if name is not None else plot_name(score))
    try:
        atomic_write_bytes(path, render_clip(trace, score))
    except OSError as exc:
        raise DmsError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return path


__all__ = ["atomic_write_bytes", "plot_name", "render_clip", "write_plot"]
