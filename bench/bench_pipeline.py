"""Pipeline benchmark: end-to-end fps on recorded files (1 and 2 cores), live latency percentiles at the
clip's real rate on one core (capture to R available; goal p99 < 30 ms at 30 fps), and ``--jobs 2``
throughput against ``--jobs 1``.

Each measurement runs in a fresh subprocess pinned to the cores it names (``os.sched_setaffinity``) with as
many torch threads, so the numbers do not depend on what this process already imported. Run with
``python -m bench pipeline`` (or ``python bench/bench_pipeline.py [--device cuda] [--quick]``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VIDEOS = ROOT.parent / "shared" / "data" / "videos"
CLIP_EXTS = {".mp4", ".mpg", ".avi"}
BATCH_DEFAULT = 16  # dms/defaults.toml [pipeline] batch_frames

_RECORDED = r"""
import json, os, sys, time, dataclasses
cores, threads, device = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
mode, batch = sys.argv[4].split(":")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, set(cores))
from dms.config import load_config
from dms.pipeline import DmsPipeline, build_face_stage, iter_pipeline
cfg = load_config(None)
pcfg = dataclasses.replace(cfg.pipeline, torch_threads=threads, face_mode=mode, batch_frames=int(batch))
cfg = dataclasses.replace(cfg, pipeline=pcfg)
face = build_face_stage(cfg, device)  # network construction (~1.5 s) is not part of the frame rate
for _ in iter_pipeline(sys.argv[5], cfg, pipeline=DmsPipeline(cfg, device=device, face_stage=face)):
    break  # warm-up
frames, t0, face_ms = 0, time.perf_counter(), 0.0
for clip in sys.argv[5:]:
    face.reset()
    pipe = DmsPipeline(cfg, device=device, face_stage=face)
    for item in iter_pipeline(clip, cfg, pipeline=pipe):
        frames += 1
        face_ms += item.record.face_ms
wall = time.perf_counter() - t0
print(json.dumps({"frames": frames, "wall_s": wall, "fps": frames / wall, "face_ms": face_ms / frames}))
"""

_LIVE = r"""
import json, os, sys, dataclasses
cores, device, clip, seconds = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3], float(sys.argv[4])
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, set(cores))
import numpy as np
from dms.config import load_config
from dms.pipeline import DmsPipeline, iter_pipeline
cfg = load_config(None)
cfg = dataclasses.replace(cfg, pipeline=dataclasses.replace(cfg.pipeline, torch_threads=len(cores)))
pipe = DmsPipeline(cfg, device=device)
for _ in iter_pipeline(clip, cfg, pipeline=DmsPipeline(cfg, device=device)):  # warm-up
    break
lat, face, n = [], [], 0
gen = iter_pipeline(clip, cfg, live=True, loop=True, pipeline=pipe)
for item in gen:
    n += 1
    lat.append(item.record.latency_ms)
    face.append(item.record.face_ms)
    last = item.record.frame_index
    if item.record.timestamp_s >= seconds:
        break
gen.close()
lat = np.array(lat)
print(json.dumps({
    "frames": n, "p50": float(np.percentile(lat, 50)), "p90": float(np.percentile(lat, 90)),
    "p99": float(np.percentile(lat, 99)), "max": float(lat.max()), "face_ms": float(np.mean(face)),
    "dropped": last + 1 - n,
}))
"""


def _py(code: str, *args: str, timeout: float = 600) -> dict[str, float]:
    r = subprocess.run(
        [sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    if r.returncode != 0:
        raise RuntimeError(r.stderr.strip().splitlines()[-1] if r.stderr.strip() else f"exit {r.returncode}")
    out: dict[str, float] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


def _cores(n: int) -> list[int]:
    avail = (
        sorted(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else list(range(os.cpu_count() or 1))
    )
    return avail[:n]


def _batch(folder: Path, jobs: int, device: str) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "bridge.cli",
                "dms",
                str(folder),
                "--jobs",
                str(jobs),
                "--out",
                out,
                "--json",
            ]
            + ["--device", device],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=900,
        )
        wall = time.perf_counter() - t0
    if r.returncode not in (0, 1):
        raise RuntimeError(r.stderr.strip()[-300:])
    res = json.loads(r.stdout)
    return {"frames": res["frames_processed"], "wall_s": wall, "fps": res["frames_processed"] / wall}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_pipeline", description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu", choices=("cpu", "cuda", "auto"))
    ap.add_argument("--quick", action="store_true", help="fewer clips and one live pass")
    args = ap.parse_args(argv if argv is not None else [])
    clips = sorted(str(p) for p in VIDEOS.iterdir() if p.suffix in CLIP_EXTS) if VIDEOS.is_dir() else []
    if not clips:
        print(f"no clips in {VIDEOS}; nothing to measure")
        return 1
    if args.quick:
        clips = clips[:2]
    ncpu = len(_cores(64))
    print(f"clips: {len(clips)} from {VIDEOS} | usable cores: {ncpu} | device: {args.device}")

    print("\n-- recorded files, end-to-end frames/s (decode thread + face + features + temporal + R)")
    print("   cores = CPU affinity of the process; torch = intra-op threads of the face networks")
    print("   per_frame batch B: recorded files go through the face networks B frames at a time ([pipeline]")
    print(f"   batch_frames, default {BATCH_DEFAULT}); batch 1 = frame by frame")
    base: dict[str, float] = {}
    for mode in ("per_frame:1", f"per_frame:{BATCH_DEFAULT}", "tracking:1"):
        label = mode.replace(":1", "").replace("per_frame:", "per_frame batch ")
        for n, threads, subset in ((1, 1, clips), (2, 1, clips), (2, 2, clips[:1])):
            if n > ncpu:
                print(f"  {label:17s} {n} cores: skipped (only {ncpu} usable)")
                continue
            try:
                r = _py(
                    _RECORDED, json.dumps(_cores(n)), str(threads), args.device, mode, *subset, timeout=120
                )
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"  {label:17s} {n} cores, torch {threads}: failed ({str(exc)[:80]})")
                continue
            base.setdefault(mode, r["fps"])
            print(
                f"  {label:17s} {n} core{'s' if n > 1 else ' '}, torch {threads}: {r['fps']:6.1f} frames/s  "
                f"({int(r['frames'])} frames in {r['wall_s']:.2f} s, face stage {r['face_ms']:.1f} ms/frame, "
                f"x{r['fps'] / base[mode]:.2f} vs 1 core)"
            )

    print("\n-- live replay on one core: latency from frame release to R available (ms)")
    for clip in [c for c in clips if "carphone" in c] or clips[:1]:
        seconds = 4.0 if args.quick else 12.0
        r = _py(_LIVE, json.dumps(_cores(1)), args.device, clip, str(seconds))
        verdict = "meets" if r["p99"] < 30.0 else "MISSES"
        print(
            f"  {Path(clip).name} (looped, {seconds:.0f} s of video): {int(r['frames'])} frames  "
            f"p50 {r['p50']:.1f}  p90 {r['p90']:.1f}  p99 {r['p99']:.1f}  max {r['max']:.1f}  "
            f"(face {r['face_ms']:.1f} ms, dropped {int(r['dropped'])}) -> {verdict} the p99 < 30 ms goal"
        )

    print("\n-- batch throughput, hmvfas dms FOLDER --jobs N (frames/s over the whole run incl. start-up)")
    copies = 1 if args.quick else 3  # enough work per worker that process start-up (~3 s) does not dominate
    print(f"   {len(clips)} clips x {copies} copies; each worker starts once and builds the networks once")
    with tempfile.TemporaryDirectory() as d:
        for c in clips:
            for k in range(copies):
                os.symlink(c, Path(d) / f"{Path(c).stem}_{k}{Path(c).suffix}")
        one = _batch(Path(d), 1, args.device)
        print(f"  --jobs 1: {one['fps']:6.1f} frames/s ({one['frames']} frames, {one['wall_s']:.1f} s)")
        if ncpu >= 2:
            two = _batch(Path(d), 2, args.device)
            print(
                f"  --jobs 2: {two['fps']:6.1f} frames/s ({two['frames']} frames, {two['wall_s']:.1f} s)  "
                f"speed-up x{two['fps'] / one['fps']:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
