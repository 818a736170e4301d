"""Cost of Rerun logging per frame (hot path and logging thread), with and without images, and the size
of a recording per minute of video.

Frames come from the bundled sample clips (GRID bbaf2n 360x288, and the same frames scaled to 640x480 as a
VGA camera stand-in), with the synthetic face/records of the tests. Each mode logs the frames with the
``block`` policy (nothing dropped, so the worker's cost is measured in full), then once more paced at 25 fps
with the default ``drop`` policy to show whether a live pipeline would lose frames.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from bridge.recording import ControlRecorder, RecordingConfig, VisionRecorder
from tests.recording_support import sample_frames, synthetic_control, synthetic_face, synthetic_record

N = 150
FPS = 25.0


def _frames(size: tuple[int, int] | None) -> list[np.ndarray]:
    base = sample_frames(75)
    if size is not None:
        base = [cv2.resize(f, size, interpolation=cv2.INTER_LINEAR) for f in base]
    return [base[i % len(base)] for i in range(N)]


def _run(cfg: RecordingConfig, frames: list[np.ndarray], paced: bool) -> dict[str, float]:
    h, w = frames[0].shape[:2]
    faces = [synthetic_face(i % 75, w, h) for i in range(N)]
    recs = [synthetic_record(i, 1.75e9) for i in range(N)]
    hot: list[float] = []
    rec = VisionRecorder(cfg)
    t_start = time.perf_counter()
    for i in range(N):
        if paced:
            delay = t_start + i / FPS - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        t0 = time.perf_counter()
        rec.log(recs[i], frames[i], faces[i])
        hot.append((time.perf_counter() - t0) * 1000.0)
    t_close = time.perf_counter()
    rec.close()
    close_ms = (time.perf_counter() - t_close) * 1000.0
    s = rec.stats
    size = cfg.rrd_path.stat().st_size if cfg.rrd_path is not None else 0
    hot.sort()
    return {
        "hot_p50_ms": statistics.median(hot), "hot_p99_ms": hot[int(0.99 * (len(hot) - 1))],
        "worker_ms": s.mean_handle_ms, "close_ms": close_ms, "dropped": s.items_dropped + s.images_dropped,
        "bytes_per_frame": size / N, "mb_per_min": size / N * FPS * 60 / 1e6,
    }


def _control_cost(path: Path, steps: int = 3000) -> tuple[float, float, float]:
    """(hot-path us per step, logging-thread ms per step, bytes per step) of ControlRecorder."""
    rec = ControlRecorder(RecordingConfig(rrd_path=path, queue_policy="block", queue_size=steps + 10))
    msgs = [synthetic_control(k, 1.75e9) for k in range(steps)]
    t0 = time.perf_counter()
    for m in msgs:
        rec.log_step(m)
    hot_us = (time.perf_counter() - t0) / steps * 1e6
    rec.close()  # waits until the logging thread has sent everything
    return hot_us, 1000.0 * rec.stats.busy_s / steps, path.stat().st_size / steps


def main() -> int:
    print(f"{N} frames per mode; size per minute at {FPS:g} fps; hot = VisionRecorder.log() on the pipeline "
          "thread, worker = encode + rr.log on the logging thread")
    print("flat out: frames logged back to back (worker always busy, policy block); "
          "paced: 25 fps, policy drop")
    header = (f"{'frames':<9} {'mode':<16} {'worker ms':>9} {'KiB/frame':>10} {'MB/min':>7} | flat out: "
              f"{'hot p50':>7} {'p99':>6} | paced: {'hot p50':>7} {'p99':>6} {'drops':>5}")
    print(header)
    print("-" * len(header))
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for label, size in (("360x288", None), ("640x480", (640, 480))):
            frames = _frames(size)
            modes = {
                "jpeg q80": RecordingConfig(),
                "jpeg q80 + blur": RecordingConfig(blur_faces=True),
                "raw": RecordingConfig(jpeg_quality=0),
                "no frames": RecordingConfig(frames=False),
            }
            for name, base in modes.items():
                path = Path(tmp) / f"{label}-{name.replace(' ', '_')}.rrd"
                full = _run(replace(base, rrd_path=path, queue_policy="block"), frames, paced=False)
                paced = _run(replace(base, rrd_path=path), frames, paced=True)
                results[(label, name)] = full
                results[(label, name, "paced")] = paced
                f, pc = full, paced
                print(f"{label:<9} {name:<16} {f['worker_ms']:9.2f} {f['bytes_per_frame'] / 1024:10.1f} "
                      f"{f['mb_per_min']:7.1f} |           {f['hot_p50_ms']:7.3f} {f['hot_p99_ms']:6.2f} "
                      f"|         {pc['hot_p50_ms']:7.3f} {pc['hot_p99_ms']:6.2f} {int(pc['dropped']):5d}")
        hot_us, worker_ms, b = _control_cost(Path(tmp) / "control.rrd")
    print(f"\ncontroller, 3000 steps: {hot_us:.1f} us per step on the control thread, {worker_ms:.3f} ms "
          f"per step on the logging thread, {b:.0f} B per step ({b * 6000 / 1e6:.1f} MB/min at 100 Hz)")
    j, n = results[("640x480", "jpeg q80")], results[("640x480", "no frames")]
    jp = results[("640x480", "jpeg q80", "paced")]
    r = results[("640x480", "raw")]
    ratio = j["worker_ms"] / max(n["worker_ms"], 1e-9)
    raw_x = r["bytes_per_frame"] / j["bytes_per_frame"]
    print(f"\n640x480: images cost {ratio:.1f}x the logging-thread time of no-frames; raw is {raw_x:.0f}x "
          f"the size of JPEG q80; at 25 fps the pipeline thread pays {jp['hot_p50_ms']:.3f} ms per frame "
          f"(median; p99 {jp['hot_p99_ms']:.2f} ms)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
