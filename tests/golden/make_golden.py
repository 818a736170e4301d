"""Regenerate the golden files that pin the behaviour of dms.sources and the temporal stage (dms.state.temporal).

Written before the sources and DriverMonitor were split into readers / detectors, and run on that code, so the
split is checked to be bit-identical (tests/test_golden.py). Run from the repository root:

    python -m tests.golden.make_golden                  # everything, the clip features recomputed by the pipeline
    python -m tests.golden.make_golden --temporal-only  # the temporal stage only, on the stored clip features

``sources.json``: for each sample clip, every decoded frame's index and timestamp and one SHA-256 over all the
pixels, recorded and looped. ``temporal.json``: the FrameFeatures the pipeline computed on the sample clips (the
input of the temporal stage, so the check is free of torch rounding) and, for those and a seeded synthetic stream
with blinks, long closures, yawns, talking, look-aways and gaps, a SHA-256 over every TemporalState and the events.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from dms.features import FrameFeatures

ROOT = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
CLIPS = ("bbaf2n.mpg", "grid_joined_covered.mp4", "id2_vcd_swwp2s.mpg")
LOOPED_FRAMES = 200  # frames read from a looped clip (bbaf2n: 75 frames, so it wraps twice)


def source_digest(spec: Path, loop: bool = False, limit: int | None = None) -> dict[str, Any]:
    from dms.sources import open_source

    h = hashlib.sha256()
    frames: list[list[float]] = []
    with open_source(spec, loop=loop) as src:
        for frame in src:
            frames.append([frame.index, frame.timestamp_s])
            h.update(np.ascontiguousarray(frame.image).tobytes())
            if limit is not None and len(frames) >= limit:
                break
    return {"frames": frames, "pixels_sha256": h.hexdigest()}


def _num(v: Any) -> Any:
    """JSON-safe value: NaN / inf as strings (json.dumps would write invalid JSON)."""
    if isinstance(v, float) and not math.isfinite(v):
        return repr(v)
    if isinstance(v, list | tuple):
        return [_num(x) for x in v]
    if isinstance(v, dict):
        return {k: _num(x) for k, x in v.items()}
    return v


def features_to_json(f: FrameFeatures | None) -> Any:
    return None if f is None else _num(dataclasses.asdict(f))


def features_from_json(d: Any) -> FrameFeatures | None:
    if d is None:
        return None
    return FrameFeatures(**{k: (float(v) if isinstance(v, str) else v) for k, v in d.items()})


def run_monitor(stream: Iterable[tuple[float, FrameFeatures | None, int]]) -> dict[str, Any]:
    """Feed ``stream`` to a default DriverMonitor; hash every state, list every event (finish() included)."""
    from dms.state.temporal import DriverMonitor, TemporalConfig

    # the golden files were computed with the defaults of that time; closed_eye_ratio's default moved from 0.45
    # to 0.25 with the attention mesh (its shut eyelids measure lower), so the comparison pins the old value
    monitor = DriverMonitor(TemporalConfig(closed_eye_ratio=0.45))
    h = hashlib.sha256()
    events: list[Any] = []
    n = 0
    last_t = None
    for t, f, index in stream:
        state = monitor.update(t, f, index)
        row = dataclasses.asdict(state)
        events.extend(row.pop("new_events"))
        h.update(repr(sorted(row.items())).encode())
        n += 1
        last_t = t
    events.extend(dataclasses.asdict(e) for e in monitor.finish(last_t))
    return {"frames": n, "states_sha256": h.hexdigest(), "events": _num(events)}


def synthetic_stream(seed: int = 13, seconds: float = 400.0, fps: float = 30.0) -> list[tuple[float, Any, int]]:
    """Eyes open with noise, blinks, long closures, yawns, talking, look-aways, a lost face and jittered clocks."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, Any, int]] = []
    t = 5.0
    i = 0
    while t < 5.0 + seconds:
        u = t - 5.0
        efv = 0.30 + 0.01 * rng.standard_normal()
        phase = u % 7.0
        if phase < 0.15:  # a blink every 7 s
            efv *= 0.4
        if u % 53.0 < 1.2 and u > 10:  # a long closure
            efv *= 0.35
        mfv = 0.05 + 0.01 * rng.standard_normal()
        if 60 < u % 90.0 < 62.5:  # a yawn
            mfv = 0.7
        if 30 < u % 45.0 < 33:  # talking: fast mouth swings
            mfv = 0.3 + 0.25 * math.sin(u * 20.0)
        yaw = 2.0 * rng.standard_normal()
        pitch = 1.5 * rng.standard_normal()
        if 100 < u % 120.0 < 102:  # looking away
            yaw += 45.0
        feats: FrameFeatures | None = FrameFeatures(
            efv_left=efv,
            efv_right=efv,
            efv=efv,
            mfv=mfv,
            h_f=abs(0.5 + 0.1 * rng.standard_normal()),
            yaw_deg=yaw,
            pitch_deg=pitch,
            roll_deg=0.0,
            interocular_px=80.0,
            presence_score=0.99,
        )
        if 150 < u < 151.5 or 300 < u < 300.2:
            feats = None  # face lost (a long and a short gap)
        elif 200 < u < 200.5:
            feats = dataclasses.replace(feats, efv=math.nan)  # invalid features
        out.append((t, feats, i))
        i += 1
        t += (1.0 / fps) * (1.0 + 0.2 * (rng.random() - 0.5))
        if 250 < u < 251:
            t += 0.7  # a hole in the clock longer than max_gap_s
    return out


def clip_features(clip: Path) -> list[list[Any]]:
    from dms.pipeline import iter_pipeline

    rows: list[list[Any]] = []
    for item in iter_pipeline(clip):
        rows.append([item.frame.index, item.frame.timestamp_s, features_to_json(item.features)])
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--temporal-only",
        action="store_true",
        help="recompute only the temporal stage's states and events, on the clip features already stored in"
        " temporal.json (a change of the temporal stage; the features, its input, and sources.json stay as they are)",
    )
    args = ap.parse_args(argv)
    if args.temporal_only:
        stored = json.loads((HERE / "temporal.json").read_text())
        clip_rows = {name: stored[name]["features"] for name in CLIPS}
    else:
        sources = {name: source_digest(ROOT / "sample_videos" / name) for name in CLIPS}
        loop = source_digest(ROOT / "sample_videos" / CLIPS[0], loop=True, limit=LOOPED_FRAMES)
        sources["bbaf2n.mpg (loop)"] = loop
        (HERE / "sources.json").write_text(json.dumps(sources, indent=1) + "\n")
        clip_rows = {name: clip_features(ROOT / "sample_videos" / name) for name in CLIPS}
    temporal: dict[str, Any] = {"synthetic": run_monitor(synthetic_stream())}
    for name in CLIPS:
        rows = clip_rows[name]
        stream = [(ts, features_from_json(f), int(index)) for index, ts, f in rows]
        temporal[name] = {"features": rows, **run_monitor(stream)}
    (HERE / "temporal.json").write_text(json.dumps(temporal, separators=(",", ":")) + "\n")


if __name__ == "__main__":
    main()
