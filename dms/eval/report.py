"""Reports of an evaluation: the JSON document (every labelled and detected event, which matched which) and
the text table (per clip, overall, and the worst clips with their misses and extra detections)."""

from __future__ import annotations

from dms.eval.blinks import ClipScore, overall
from dms.eval.match import Interval

WORST_CLIPS = 3  # the text report details at most this many clips below F1 1


def _event(iv: Interval, index: int, fps: float) -> dict[str, object]:
    return {
        "index": index,
        "kind": iv.kind,
        "onset_frame": iv.onset_frame,
        "last_frame": iv.last_frame,
        "onset_s": iv.onset_frame / fps,
        "offset_s": (iv.last_frame + 1) / fps,  # end of the last frame
    }


def clip_json(s: ClipScore) -> dict[str, object]:
    """One clip: counts, the span, every labelled and detected event and the matching."""
    match_of_label = {j: i for j, i in s.match.pairs}
    match_of_det = {i: j for j, i in s.match.pairs}
    excluded = set(s.match.excluded_detected)
    labelled = [{**_event(iv, j, s.fps), "matched_detection": match_of_label.get(j)} for j, iv in enumerate(s.labelled)]
    detected = [
        {**_event(iv, i, s.fps), "scored": i not in excluded, "matched_label": match_of_det.get(i)}
        for i, iv in enumerate(s.detected)
    ]
    return {
        "name": s.name,
        "precision": s.precision,
        "recall": s.recall,
        "f1": s.f1,
        "true_events": s.true_events,
        "detected_events": s.scored_detections,
        "matched": s.matched,
        "video_frames": s.video_frames,
        "fps": s.fps,
        "labels": s.labels.source,
        "labels_detail": s.labels.detail,
        "slack_frames": s.slack_frames,
        "span": {
            "first_frame": s.labels.span.first_frame,
            "last_frame": s.labels.span.last_frame,
            "start_s": s.labels.span.first_frame / s.fps,
            "end_s": (s.labels.span.last_frame + 1) / s.fps,
        },
        "labelled": labelled,
        "detected": detected,
        "matches": [{"label": j, "detection": i} for j, i in s.match.pairs],
        "unmatched_labelled": list(s.match.unmatched_labelled),
        "unmatched_detected": list(s.match.unmatched_detected),
        "excluded_detected": list(s.match.excluded_detected),
    }


def report_json(scores: list[ClipScore], settings: dict[str, object] | None = None) -> dict[str, object]:
    doc: dict[str, object] = {"clips": [clip_json(s) for s in scores], "overall": overall(scores)}
    if settings is not None:
        doc["settings"] = settings
    return doc


def _frames(iv: Interval, fps: float) -> str:
    a, b = iv.onset_frame / fps, (iv.last_frame + 1) / fps
    return f"{iv.kind} frames {iv.onset_frame}-{iv.last_frame} ({a:.2f}-{b:.2f} s)"


def worst_clips(scores: list[ClipScore], n: int = WORST_CLIPS) -> list[ClipScore]:
    """Clips below F1 1, worst first (ties: more errors first, then by name)."""
    bad = [s for s in scores if s.f1 < 1.0]
    errors = {id(s): len(s.match.unmatched_labelled) + len(s.match.unmatched_detected) for s in bad}
    return sorted(bad, key=lambda s: (s.f1, -errors[id(s)], s.name))[:n]


def report_text(scores: list[ClipScore]) -> str:
    width = max([len(s.name) for s in scores] + [7])
    lines = [f"{'clip':<{width}}  precision  recall     f1  true  detected  matched  excluded"]
    for s in scores:
        lines.append(
            f"{s.name:<{width}}  {s.precision:9.3f}  {s.recall:6.3f}  {s.f1:5.3f}  {s.true_events:4d}  "
            f"{s.scored_detections:8d}  {s.matched:7d}  {len(s.match.excluded_detected):8d}"
        )
    o = overall(scores)
    lines.append(
        f"{'overall':<{width}}  {o['precision']:9.3f}  {o['recall']:6.3f}  {o['f1']:5.3f}  "
        f"{sum(s.true_events for s in scores):4d}  {sum(s.scored_detections for s in scores):8d}  "
        f"{sum(s.matched for s in scores):7d}  {sum(len(s.match.excluded_detected) for s in scores):8d}"
    )
    worst = worst_clips(scores)
    if worst:
        lines.append("")
        lines.append("worst clips:")
        for s in worst:
            lines.append(f"  {s.name}  F1 {s.f1:.3f}")
            for j in s.match.unmatched_labelled:
                lines.append(f"    missed: {_frames(s.labelled[j], s.fps)}")
            for i in s.match.unmatched_detected:
                lines.append(f"    extra:  {_frames(s.detected[i], s.fps)}")
    return "\n".join(lines)


__all__ = ["clip_json", "report_json", "report_text", "worst_clips"]
