"""Event matching: labelled and detected intervals (inclusive video frame ranges), the annotated span, and a
maximum one-to-one matching with a slack of a few frames.

A detected interval may match a labelled one when they overlap once each is widened by ``slack_frames`` on
both sides (d0 <= l1 + slack and l0 <= d1 + slack). Each labelled and each detected interval is used at most
once, and the matching has the largest possible number of pairs (Kuhn's augmenting paths). Each detection tries
its candidates in order of decreasing overlap: a tie-break that keeps the natural pairs, not a maximisation of the
total overlap.
Detections whose onset lies outside the annotated span are not scored: the labels say nothing there.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Interval:
    """An event on the video's frame grid: frames ``onset_frame`` .. ``last_frame`` (inclusive)."""

    onset_frame: int
    last_frame: int
    kind: str


@dataclass(frozen=True)
class Span:
    """The annotated stretch of a clip, inclusive video frames."""

    first_frame: int
    last_frame: int

    def contains(self, frame: int) -> bool:
        return self.first_frame <= frame <= self.last_frame


@dataclass(frozen=True)
class MatchResult:
    """Indices into the labelled and detected lists. ``excluded`` detections lie outside the span."""

    pairs: tuple[tuple[int, int], ...]  # (labelled index, detected index), sorted by labelled index
    unmatched_labelled: tuple[int, ...]
    unmatched_detected: tuple[int, ...]  # scored (in the span) but matched to nothing: false positives
    excluded_detected: tuple[int, ...]  # onset outside the span: not scored

    @property
    def matched(self) -> int:
        return len(self.pairs)


def _overlap(a: Interval, b: Interval) -> int:
    return min(a.last_frame, b.last_frame) - max(a.onset_frame, b.onset_frame) + 1


def maximum_matching(
    detected: list[Interval] | tuple[Interval, ...], labelled: list[Interval] | tuple[Interval, ...], slack_frames: int
) -> list[tuple[int, int]]:
    """(labelled index, detected index) pairs of a maximum one-to-one matching (see the module docstring)."""
    adj: list[list[int]] = []
    for d in detected:
        cand = [
            j
            for j, lab in enumerate(labelled)
            if d.onset_frame <= lab.last_frame + slack_frames and lab.onset_frame <= d.last_frame + slack_frames
        ]
        cand.sort(key=lambda j: (-_overlap(d, labelled[j]), j))
        adj.append(cand)
    owner: list[int | None] = [None] * len(labelled)

    def augment(i: int, seen: set[int]) -> bool:
        for j in adj[i]:
            if j in seen:
                continue
            seen.add(j)
            k = owner[j]
            if k is None or augment(k, seen):
                owner[j] = i
                return True
        return False

    for i in range(len(detected)):
        augment(i, set())
    return sorted((j, i) for j, i in enumerate(owner) if i is not None)


def match_events(
    detected: list[Interval] | tuple[Interval, ...],
    labelled: list[Interval] | tuple[Interval, ...],
    span: Span | None,
    slack_frames: int,
) -> MatchResult:
    """Score ``detected`` against ``labelled``: detections with their onset outside ``span`` are excluded (all
    are scored when ``span`` is None), the rest are matched one to one."""
    if slack_frames < 0:
        raise ValueError(f"slack_frames must be >= 0, got {slack_frames}")
    scored = [i for i, d in enumerate(detected) if span is None or span.contains(d.onset_frame)]
    excluded = tuple(i for i in range(len(detected)) if span is not None and not span.contains(detected[i].onset_frame))
    local = maximum_matching([detected[i] for i in scored], labelled, slack_frames)
    pairs = tuple((j, scored[i]) for j, i in local)
    used_l = {j for j, _ in pairs}
    used_d = {i for _, i in pairs}
    return MatchResult(
        pairs=pairs,
        unmatched_labelled=tuple(j for j in range(len(labelled)) if j not in used_l),
        unmatched_detected=tuple(i for i in scored if i not in used_d),
        excluded_detected=excluded,
    )


def ratio(a: int, b: int) -> float:
    """a / b with the convention 0/0 = 1 (nothing to find, nothing claimed)."""
    return 1.0 if b == 0 else a / b


def f1_score(precision: float, recall: float) -> float:
    return 0.0 if precision + recall <= 0.0 else 2.0 * precision * recall / (precision + recall)


__all__ = ["Interval", "MatchResult", "Span", "f1_score", "match_events", "maximum_matching", "ratio"]
