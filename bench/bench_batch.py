"""Batch benchmark: a folder of videos through ``hmvfas dms FOLDER`` with ``--jobs 1``, ``--jobs 2`` and
``--cluster local:2`` (Dask), side by side in interleaved rounds; reports frames/s and the ratios.

The goal for the Dask engine: throughput within 10 % of ``--jobs 2`` on this machine (the engine costs little).
Lockstep (dms/batch/lockstep.py, ``[pipeline] batch_videos``, default 1): ``--jobs 1`` pinned to one core with
``batch_videos=8`` (videos side by side, the attention mesh batched across them) against ``batch_videos=1`` (one
video after another, the default), same results; the ratio is what batching across videos buys a folder run on
one core.
Each run is a fresh ``hmvfas dms`` process; throughput is the batch's own figure (frames / wall seconds from the
start of the batch, worker start-up included on both sides). The folder holds ``--videos N`` copies of the
shipped demo clip (265 frames each) in two subfolders. Run with ``python -m bench batch`` or
``python bench/bench_batch.py --videos 12 --rounds 2``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLIP = ROOT / "sample_videos" / "grid_joined_covered.mp4"
MODES: dict[str, list[str]] = {
    "1core_sequential": ["--jobs", "1", "--set", "pipeline.batch_videos=1"],
    "1core_lockstep": ["--jobs", "1", "--set", "pipeline.batch_videos=8"],
    "jobs1": ["--jobs", "1"],
    "jobs2": ["--jobs", "2"],
    "dask_local2": ["--cluster", "local:2"],
}
ONE_CORE = {"1core_sequential", "1core_lockstep"}


def _run(folder: Path, out: Path, args: list[str], one_core: bool = False) -> dict[str, float]:
    cmd = [sys.executable, "-m", "bridge.cli", "dms", str(folder), "--out", str(out), "--json", *args]
    first_core = sorted(os.sched_getaffinity(0))[:1]
    pin = (lambda: os.sched_setaffinity(0, first_core)) if one_core else None  # inherited by the workers
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1800, preexec_fn=pin)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if r.returncode != 0:
        raise SystemExit(f"bench batch: {' '.join(args)} failed ({r.returncode}): {r.stderr.strip()[-400:]}")
    result = json.loads(r.stdout)
    frames = float(result["frames_processed"])
    return {"frames": frames, "wall_s": result["wall_s"], "fps": result["throughput_fps"], "cpu_fps": frames / cpu_s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench batch", description=__doc__.splitlines()[0])
    parser.add_argument("--videos", type=int, default=12, help="videos in the folder (default 12)")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved rounds per mode (default 2)")
    parser.add_argument("--lockstep-only", action="store_true", help="only the one-core lockstep comparison")
    args = parser.parse_args(argv if argv is not None else [])
    modes = {m: a for m, a in MODES.items() if m in ONE_CORE or not args.lockstep_only}
    try:
        import distributed  # noqa: F401
    except ImportError:
        if not args.lockstep_only:
            print("bench batch: dask/distributed not installed (pip install 'hmvfas[cluster]'): no --cluster run")
        modes.pop("dask_local2", None)
    with tempfile.TemporaryDirectory(prefix="hmvfas-bench-batch-") as tmp:
        folder = Path(tmp) / "videos"
        for i in range(args.videos):
            dst = folder / f"driver{i % 2}" / f"clip{i}.mp4"
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(CLIP, dst)
        runs: dict[str, list[dict[str, float]]] = {m: [] for m in modes}
        for rnd in range(args.rounds):
            for mode, extra in modes.items():
                out = Path(tmp) / f"out_{mode}_{rnd}"
                runs[mode].append(_run(folder, out, extra, mode in ONE_CORE))
                last = runs[mode][-1]
                print(
                    f"  round {rnd + 1} {mode}: {last['fps']:.1f} frames/s, {last['cpu_fps']:.1f} per CPU s", flush=True
                )
    best = {m: max(r["fps"] for r in rs) for m, rs in runs.items()}
    med = {m: statistics.median(r["fps"] for r in rs) for m, rs in runs.items()}
    cpu = {m: max(r["cpu_fps"] for r in rs) for m, rs in runs.items()}
    frames = int(next(iter(runs.values()))[0]["frames"])
    print(
        f"batch of {args.videos} videos, {frames} frames; best of {args.rounds} interleaved rounds (median in brackets)"
    )
    for m in runs:
        print(f"  {m:16s} {best[m]:7.1f} frames/s ({med[m]:.1f}); {cpu[m]:7.1f} frames per CPU second")
    ratios: dict[str, float] = {}
    if ONE_CORE <= set(best):
        ratios["lockstep_vs_sequential_1core"] = best["1core_lockstep"] / best["1core_sequential"]
        ratios["lockstep_vs_sequential_cpu"] = cpu["1core_lockstep"] / cpu["1core_sequential"]
        print(
            f"  one core, lockstep / one video after another: {ratios['lockstep_vs_sequential_1core']:.2f}x wall,"
            f" {ratios['lockstep_vs_sequential_cpu']:.2f}x per CPU second"
        )
    if {"jobs1", "jobs2"} <= set(best):
        ratios["jobs2_vs_jobs1"] = best["jobs2"] / best["jobs1"]
        print(f"  --jobs 2 / --jobs 1:            {ratios['jobs2_vs_jobs1']:.2f}x")
    if {"dask_local2", "jobs2"} <= set(best):
        ratios["dask_vs_jobs2"] = best["dask_local2"] / best["jobs2"]
        print(f"  --cluster local:2 / --jobs 2:   {ratios['dask_vs_jobs2']:.2f}x (goal >= 0.90)")
    bench_out = ROOT / "bench" / "results"
    bench_out.mkdir(parents=True, exist_ok=True)
    (bench_out / "batch.json").write_text(
        json.dumps({"runs": runs, "best_fps": best, "best_cpu_fps": cpu, **ratios}, indent=2)
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
