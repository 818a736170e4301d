"""Batch mode: every video of a folder in N worker processes, one result folder per video plus a table.

Each worker runs :func:`dms.pipeline.run_to_folder` on one video into ``OUT/<video stem>/``. A video that
fails (unreadable, truncated before the first frame, ...) is reported with its one-line reason and the
others finish. The combined table goes to ``OUT/batch_summary.csv`` and ``OUT/batch_summary.json``
(atomic writes). Workers use the ``spawn`` start method (no inherited threads or torch state) and one torch
thread each (``[pipeline] torch_threads``), so throughput scales with cores.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import functools
import io
import multiprocessing
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dms.config import DmsConfig
from dms.errors import DmsError
from dms.outputs import atomic_write_json, atomic_write_text
from dms.sources import list_videos

TABLE_COLUMNS: tuple[str, ...] = (
    "video",
    "status",
    "reason",
    "out_dir",
    "frames_processed",
    "face_present_fraction",
    "blinks",
    "long_closures",
    "yawns",
    "look_aways",
    "mean_perclos",
    "mean_reaction_time_s",
    "processing_fps",
    "latency_p99_ms",
    "wall_s",
)


@dataclass(frozen=True)
class BatchJob:
    video: str
    out_dir: str
    config: DmsConfig
    device: str | None


def _row(
    video: Path, out_dir: Path, summary: dict[str, Any] | None, reason: str | None, wall_s: float
) -> dict[str, Any]:
    counts = (summary or {}).get("event_counts", {}) or {}
    s = summary or {}
    return {
        "video": video.name,
        "status": "ok"
        if summary is not None and s.get("complete")
        else ("failed" if summary is None else "incomplete"),
        "reason": reason or "",
        "out_dir": str(out_dir),
        "frames_processed": s.get("frames_processed"),
        "face_present_fraction": s.get("face_present_fraction"),
        "blinks": counts.get("blink", 0) if summary is not None else None,
        "long_closures": counts.get("long_closure", 0) if summary is not None else None,
        "yawns": counts.get("yawn", 0) if summary is not None else None,
        "look_aways": counts.get("look_away", 0) if summary is not None else None,
        "mean_perclos": s.get("mean_perclos"),
        "mean_reaction_time_s": s.get("mean_reaction_time_s"),
        "processing_fps": s.get("processing_fps"),
        "latency_p99_ms": (s.get("latency_ms") or {}).get("p99"),
        "wall_s": wall_s,
    }


def _worker_init() -> None:
    # The parent handles Ctrl-C and cancels; workers finish or are terminated by the pool's shutdown.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@functools.lru_cache(maxsize=1)
def _worker_face_stage(config: DmsConfig, device: str | None) -> Any:
    """The face networks of this worker process, built once (about 1.5 s) and reused for every video."""
    from dms.pipeline import build_face_stage

    return build_face_stage(config, device)


def run_job(job: BatchJob) -> dict[str, Any]:
    """Process one video (runs in a worker process); never raises for a bad video."""
    from dms.pipeline import DmsPipeline, resolve_device, run_to_folder
    from models.errors import ModelError

    t0 = time.monotonic()
    video, out_dir = Path(job.video), Path(job.out_dir)
    try:
        face = _worker_face_stage(job.config, job.device)
        face.reset()  # a new video is a new stream: forget the previous video's face
        device = resolve_device(job.device or job.config.pipeline.device)
        pipe = DmsPipeline(job.config, device=device, face_stage=face)
        summary = run_to_folder(video, out_dir, job.config, pipeline=pipe, progress=False)
    except (DmsError, ModelError) as exc:
        return _row(video, out_dir, None, str(exc), time.monotonic() - t0)
    except Exception as exc:  # a bug in one video must not lose the others
        return _row(video, out_dir, None, f"{type(exc).__name__}: {exc}", time.monotonic() - t0)
    if summary.get("source_truncated"):
        reason = f"truncated: only {summary['frames_processed']} frames decodable (their results are written)"
        row = _row(video, out_dir, summary, reason, time.monotonic() - t0)
        row["status"] = "failed"
        return row
    return _row(video, out_dir, summary, None, time.monotonic() - t0)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def _csv_cell(v: Any) -> str:
    """A batch_summary.csv cell: floats as round-trip text (reads back bit-identical), None empty."""
    return repr(v) if isinstance(v, float) else _fmt(v)


def format_table(rows: list[dict[str, Any]]) -> str:
    """A fixed-width text table of the main columns (for the terminal)."""
    cols = (
        "video",
        "status",
        "frames_processed",
        "blinks",
        "long_closures",
        "yawns",
        "mean_perclos",
        "mean_reaction_time_s",
        "processing_fps",
        "reason",
    )
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) if cells else len(c) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)).rstrip()]
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)).rstrip() for row in cells]
    return "\n".join(lines)


def run_batch(
    folder: str | Path,
    out_dir: str | Path,
    config: DmsConfig,
    *,
    jobs: int = 1,
    device: str | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Process every video directly inside ``folder``; returns {"rows": [...], "jobs", "wall_s", ...}."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DmsError(f"not a directory: {folder}")
    videos = list_videos(folder)
    if not videos:
        raise DmsError(f"no videos in directory {folder}")
    if jobs < 1:
        raise DmsError(f"--jobs must be >= 1, got {jobs}")
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DmsError(f"cannot create output folder {out}: {exc.strerror}") from exc
    stems: dict[str, int] = {}
    job_list = []
    for v in videos:
        n = stems.get(v.stem, 0)
        stems[v.stem] = n + 1
        name = v.stem if n == 0 else f"{v.stem}_{v.suffix.lstrip('.')}"
        job_list.append(BatchJob(str(v), str(out / name), config, device))
    t0 = time.monotonic()
    rows: dict[str, dict[str, Any]] = {}
    ctx = multiprocessing.get_context("spawn")
    interrupted: str | None = None
    try:
        with cf.ProcessPoolExecutor(
            max_workers=min(jobs, len(job_list)), mp_context=ctx, initializer=_worker_init
        ) as ex:
            futures = {ex.submit(run_job, j): j for j in job_list}
            try:
                for fut in cf.as_completed(futures):
                    job = futures[fut]
                    try:
                        row = fut.result()
                    except Exception as exc:  # worker crashed (e.g. killed): report, keep going
                        row = _row(Path(job.video), Path(job.out_dir), None, f"worker failed: {exc}", 0.0)
                    rows[job.video] = row
                    if on_result is not None:
                        on_result(row)
            except KeyboardInterrupt:
                # videos in progress finish (workers ignore SIGINT); the queued ones are not started
                interrupted = "interrupted"
                for f in futures:
                    f.cancel()
                raise
    finally:
        result = _write_tables(folder, out, job_list, rows, jobs, time.monotonic() - t0, interrupted)
    return result


def _write_tables(
    folder: Path,
    out: Path,
    job_list: list[BatchJob],
    rows: dict[str, dict[str, Any]],
    jobs: int,
    wall: float,
    interrupted: str | None,
) -> dict[str, Any]:
    ordered = [
        rows.get(j.video)
        or {
            **_row(Path(j.video), Path(j.out_dir), None, "not run (batch interrupted)", 0.0),
            "status": "not run",
        }
        for j in job_list
    ]
    frames = sum(int(r["frames_processed"] or 0) for r in ordered)
    result = {
        "folder": str(folder),
        "jobs": jobs,
        "complete": interrupted is None,
        "videos": len(ordered),
        "ok": sum(r["status"] == "ok" for r in ordered),
        "failed": sum(r["status"] == "failed" for r in ordered),
        "wall_s": wall,
        "frames_processed": frames,
        "throughput_fps": frames / wall if wall > 0 else None,
        "rows": ordered,
    }
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TABLE_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in ordered:
        w.writerow({k: _csv_cell(r.get(k)) for k in TABLE_COLUMNS})
    atomic_write_text(out / "batch_summary.csv", buf.getvalue())
    atomic_write_json(out / "batch_summary.json", result)
    return result
