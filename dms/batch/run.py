"""Batch mode: every video under a folder, one result folder per video plus a table.

The folder is searched recursively (hidden folders skipped); ``sub/dir/clip.avi`` writes into
``OUT/sub/dir/clip/``, so equal names in different subfolders never collide (equal stems with different
extensions in one folder get the extension appended: ``clip_mp4``). Each video runs
:func:`dms.session.run_session`. A video that fails (unreadable, truncated, ...) is reported with its
one-line reason and the others finish. The combined table goes to ``OUT/batch_summary.csv`` and
``OUT/batch_summary.json`` (atomic writes). ``resume`` skips every video whose ``summary.json`` already says
complete for the same source file. Every path is made absolute here, on the client, before any worker sees it.
A batch stopped by Ctrl-C or SIGTERM writes its tables and raises :class:`BatchInterrupted` carrying them.

Executors: ``jobs`` worker processes on this machine (``spawn`` start method, no inherited threads or torch
state, one torch thread each from ``[pipeline] torch_threads``), or a Dask cluster (:mod:`dms.batch.cluster`).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import functools
import io
import json
import multiprocessing
import os
import secrets
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from control.infra.atomic import atomic_write
from control.infra.outputs import OutputWriteError, describe_os_error
from control.infra.provenance import Invocation
from dms.batch.cluster import MARKER_PREFIX, absolute_job, parse_cluster_spec, run_on_cluster
from dms.batch.job import BatchJob
from dms.config import DmsConfig
from dms.errors import DmsError
from dms.outputs import SUMMARY_JSON, atomic_write_json
from dms.pipeline import DmsPipeline, build_face_stage, resolve_device
from dms.progress import Progress
from dms.session import SessionOptions, SourceSpec, run_session
from dms.sources import VIDEO_EXTENSIONS, natural_key
from models.errors import ModelError

RESUMED = "resumed: already complete"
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
    "retries",
)


def printable_path(text: str) -> str:
    """A path as text that any UTF-8 writer accepts: undecodable bytes of the file name shown as ``\\xNN``."""
    return os.fsencode(text).decode("utf-8", "backslashreplace")


def find_videos(folder: Path, *, exclude: Path | None = None) -> list[Path]:
    """Video files under ``folder`` (recursively, by extension; hidden folders and ``exclude`` skipped), in
    natural order of their relative paths."""
    found: list[Path] = []
    skip = exclude.resolve() if exclude is not None else None
    for root, dirs, files in os.walk(folder):
        here = Path(root)
        dirs[:] = [d for d in dirs if not d.startswith(".") and (skip is None or (here / d).resolve() != skip)]
        found += [here / f for f in files if Path(f).suffix.lower() in VIDEO_EXTENSIONS and not f.startswith(".")]
    return sorted(found, key=lambda p: natural_key(p.relative_to(folder).as_posix()))


def plan_jobs(
    folder: Path,
    out: Path,
    config: DmsConfig,
    device: str | None,
    *,
    frames_format: str = "csv",
    landmarks: bool = False,
    invocation: Invocation | None = None,
) -> list[BatchJob]:
    """One job per video under ``folder``, each with its own output folder under ``out`` (no collisions)."""
    jobs: list[BatchJob] = []
    taken: set[str] = set()
    for video in find_videos(folder, exclude=out):
        rel = video.relative_to(folder)
        key = rel.with_suffix("").as_posix()
        if key in taken:
            key = f"{key}_{video.suffix.lstrip('.').lower()}"
        taken.add(key)
        jobs.append(
            BatchJob(str(video), str(out / key), config, device, rel.as_posix(), frames_format, landmarks, invocation)
        )
    return jobs


def _completed_summary(job: BatchJob) -> dict[str, Any] | None:
    """The summary of an earlier complete run of this job's video, or None (missing, partial, other source)."""
    try:
        summary = json.loads((Path(job.out_dir) / SUMMARY_JSON).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(summary, dict) or summary.get("complete") is not True or summary.get("source_truncated"):
        return None
    source = summary.get("source")
    return summary if isinstance(source, str) and os.path.abspath(source) == os.path.abspath(job.video) else None


def _row(
    video: Path,
    out_dir: Path,
    summary: dict[str, Any] | None,
    reason: str | None,
    wall_s: float,
    name: str | None = None,
) -> dict[str, Any]:
    counts = (summary or {}).get("event_counts", {}) or {}
    s = summary or {}
    return {
        "video": printable_path(name or video.name),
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
        "retries": 0,
    }


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C (or SIGTERM turned into it) stopped a batch; ``result`` is what the tables written then say."""

    def __init__(self, result: dict[str, Any]) -> None:
        super().__init__("batch interrupted")
        self.result = result


RETRY_NOTE = "after retry"


def retry_note(row: dict[str, Any]) -> dict[str, Any]:
    """A row whose task ran again after its worker died: its reason starts ``after retry (N worker death(s) while
    it ran)``, so the batch reports ``ok after retry`` (the status stays the outcome: ok, failed)."""
    n = int(row.get("retries") or 0)
    if n == 0:
        return row
    note = f"{RETRY_NOTE} ({n} worker death{'s' if n > 1 else ''} while it ran)"
    return {**row, "reason": f"{note}; {row['reason']}" if row["reason"] else note}


def _worker_init() -> None:
    # The parent handles Ctrl-C and cancels; workers finish or are terminated by the pool's shutdown.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@functools.lru_cache(maxsize=4)
def _worker_face_stage(config: DmsConfig, device: str | None) -> Any:
    """The face networks of this worker process, built once (about 1.5 s) and reused for every video."""

    return build_face_stage(config, device)


def run_job(job: BatchJob) -> dict[str, Any]:
    """Process one video (runs in a worker process); never raises for a bad video."""
    return _run_video(job, None)


def lockstep_capable(config: DmsConfig) -> bool:
    """Whether a batch with this configuration runs ``[pipeline] batch_videos`` videos side by side per worker
    (dms/batch/lockstep.py): the attention mesh in tracking mode (per_frame mode batches within each video)."""
    p = config.pipeline
    return p.batch_videos > 1 and p.face_mode == "tracking" and config.face.landmark_model == "attention"


def run_lockstep_jobs(jobs: list[BatchJob]) -> list[dict[str, Any]]:
    """Process several videos side by side in this worker, each tracked on its own, their network calls batched
    across the videos (dms/batch/lockstep.py; each video's results are those of running it alone). The jobs share
    one configuration and device. Never raises for a bad video."""

    # lazy: loads torch (start-up time)
    import torch

    # lazy: loads torch (start-up time)
    from dms.batch.lockstep import Lockstep, LockstepAttention, LockstepBackend, lockstep_networks
    from dms.face import FaceStage
    from models.attention import AttentionPipeline
    from models.pipeline import BatchInferenceBackend

    shared = _worker_face_stage(jobs[0].config, jobs[0].device)
    backend, pipeline = shared.backend, shared.pipeline
    if len(jobs) == 1 or not (isinstance(backend, BatchInferenceBackend) and isinstance(pipeline, AttentionPipeline)):
        return [run_job(j) for j in jobs]
    lock = Lockstep(len(jobs), lockstep_networks(backend, pipeline.attention))
    stages = [
        FaceStage(
            j.config.face,
            backend=LockstepBackend(lock, backend),
            attention_backend=LockstepAttention(lock),
            input_crops=pipeline.input_crops,
        )
        for j in jobs
    ]
    rows: list[dict[str, Any] | None] = [None] * len(jobs)

    threads_per_op = torch.get_num_threads()

    def work(i: int) -> None:
        # torch.set_num_threads sets OpenMP's thread count for the calling thread only: a new thread would run
        # the networks' BLAS calls with OpenMP's default instead (other blocking: results off by ~5e-7 px from
        # the one-video path, and more threads than this worker was given)
        torch.set_num_threads(threads_per_op)
        try:
            rows[i] = _run_video(jobs[i], stages[i], len(jobs))
        finally:
            lock.leave()

    threads = [threading.Thread(target=work, args=(i,), name=f"lockstep-{i}", daemon=True) for i in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return [r if r is not None else _failed_row(j, "lockstep thread failed") for j, r in zip(jobs, rows, strict=True)]


def _run_video(job: BatchJob, stage: Any, batch_videos: int = 1) -> dict[str, Any]:
    """One video through ``stage`` (None: this worker's shared face stage); ``batch_videos``: how many videos run
    side by side with it (summary.json's ``face_batch_videos``)."""

    t0 = time.monotonic()
    video, out_dir, name = Path(job.video), Path(job.out_dir), job.name or None
    try:
        face = stage if stage is not None else _worker_face_stage(job.config, job.device)
        face.reset()  # a new video is a new stream: forget the previous video's face
        device = resolve_device(job.device or job.config.pipeline.device)
        pipe = DmsPipeline(job.config, device=device, face_stage=face)
        options = SessionOptions(
            out_dir=out_dir,
            progress=False,
            frames_format=job.frames_format,
            landmarks=job.landmarks,
            info={"face_batch_videos": batch_videos},
            invocation=job.invocation,
        )
        result = run_session(SourceSpec(path=video), job.config, options, pipeline=pipe)
        summary = result.summary
        assert summary is not None  # an output folder was given
    except (DmsError, ModelError) as exc:
        return _row(video, out_dir, None, str(exc), time.monotonic() - t0, name)
    except Exception as exc:  # a bug in one video must not lose the others
        return _row(video, out_dir, None, f"{type(exc).__name__}: {exc}", time.monotonic() - t0, name)
    if summary.get("source_truncated"):
        reason = f"truncated: only {summary['frames_processed']} frames decodable (their results are written)"
        row = _row(video, out_dir, summary, reason, time.monotonic() - t0, name)
        row["status"] = "failed"
        return row
    return _row(video, out_dir, summary, None, time.monotonic() - t0, name)


def run_job_list(jobs: list[BatchJob]) -> list[dict[str, Any]]:
    """``run_job`` of each video in turn (one worker task)."""
    return [run_job(j) for j in jobs]


def _failed_row(job: BatchJob, reason: str) -> dict[str, Any]:
    return _row(Path(job.video), Path(job.out_dir), None, reason, 0.0, job.name or None)


def _spread_devices(jobs: list[BatchJob], device: str | None, workers: int) -> list[BatchJob]:
    """``cuda`` with several visible GPUs: job i goes to ``cuda:(i % GPUs)`` so workers share them out."""
    if device not in ("cuda", "auto") or workers < 2:
        return jobs
    try:
        # lazy: loads torch (start-up time)
        import torch
    except ImportError:
        return jobs
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count < 2:
        return jobs
    return [dataclasses.replace(j, device=f"cuda:{i % count}") for i, j in enumerate(jobs)]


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
    cluster: str | None = None,
    resume: bool = False,
    progress: bool | None = None,
    frames_format: str = "csv",
    landmarks: bool = False,
    dashboard: bool = False,
    invocation: Invocation | None = None,
) -> dict[str, Any]:
    """Process every video under ``folder``; returns {"rows": [...], "jobs", "wall_s", ...}.

    ``jobs``: worker processes on this machine; ``cluster``: a Dask cluster spec (see :mod:`dms.batch.cluster`)
    instead (``dashboard``: a LocalCluster serves Dask's dashboard). ``resume``: skip videos already complete in
    ``out_dir``. ``progress``: a bar over the whole batch (videos done) on a terminal; None shows it when stderr
    is a TTY. Ctrl-C: the tables are written, then :class:`BatchInterrupted` (a KeyboardInterrupt) is raised.
    ``invocation``: the command line's config file and overrides, in every summary's ``provenance`` and in
    ``batch_summary.json``'s.

    Long because: the signature and this docstring are 27 of its lines (every option of a batch, documented
    once); the body is under 60.
    """
    folder = Path(os.path.abspath(folder))  # resolved on the client: workers may run in any folder
    if not folder.is_dir():
        raise DmsError(f"not a directory: {folder}")
    if jobs < 1:
        raise DmsError(f"--jobs must be >= 1, got {jobs}")
    spec = parse_cluster_spec(cluster) if cluster is not None else None
    out = Path(os.path.abspath(out_dir))
    invocation = invocation or Invocation("dms")
    job_list = plan_jobs(
        folder, out, config, device, frames_format=frames_format, landmarks=landmarks, invocation=invocation
    )
    if not job_list:
        raise DmsError(f"no videos in directory {folder}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DmsError(f"cannot create output folder {out}: {exc.strerror}") from exc
    t0 = time.monotonic()
    rows: dict[str, dict[str, Any]] = {}
    bar = Progress("batch", len(job_list), enabled=progress)

    def done(job: BatchJob, row: dict[str, Any]) -> None:
        row = retry_note(row)
        rows[job.video] = row
        bar.update()
        if on_result is not None:
            on_result(row)

    todo: list[BatchJob] = []
    for job in job_list:
        previous = _completed_summary(job) if resume else None
        if previous is not None:
            row = _row(Path(job.video), Path(job.out_dir), previous, RESUMED, 0.0, job.name)
            done(job, row)
        else:
            todo.append(job)
    finished = interrupted = False
    marker = out / f"{MARKER_PREFIX}{os.getpid()}-{secrets.token_hex(4)}"
    try:
        if todo and spec is not None:
            marker.write_text("a batch is running; its workers check that they see this folder\n", encoding="utf-8")
            run_on_cluster(
                [absolute_job(j, str(marker)) for j in todo], spec, run_job, _failed_row, done, dashboard=dashboard
            )
        elif todo:
            _run_local(_spread_devices(todo, device, jobs), jobs, done, config)
        finished = True
    except KeyboardInterrupt:
        interrupted = True
    finally:
        marker.unlink(missing_ok=True)
        bar.close(finished=finished)
        workers = spec.describe() if spec is not None else jobs
        provenance = batch_provenance(config, invocation, folder, len(job_list))
        result = _write_tables(folder, out, job_list, rows, workers, time.monotonic() - t0, not finished, provenance)
    if interrupted:
        raise BatchInterrupted(result)
    return result


def batch_provenance(config: DmsConfig, invocation: Invocation, folder: Path, videos: int) -> dict[str, Any]:
    """``batch_summary.json``'s provenance: the batch's configuration and models, the folder as its input (each
    video's own identity is in its ``summary.json``)."""
    # lazy: loads torch (start-up time)
    from dms.provenance import run_provenance

    block = run_provenance(config, invocation, source=None)
    block["inputs"] = [{"path": str(folder), "kind": "folder of videos", "videos": videos}]
    return block


def lockstep_groups(job_list: list[BatchJob], jobs: int, batch_videos: int) -> list[list[BatchJob]]:
    """Consecutive groups of at most ``batch_videos`` videos, small enough that ``jobs`` workers all get one;
    videos on different devices never share a group."""
    size = max(1, min(batch_videos, -(-len(job_list) // jobs)))
    groups: list[list[BatchJob]] = []
    for job in job_list:
        if groups and len(groups[-1]) < size and groups[-1][0].device == job.device:
            groups[-1].append(job)
        else:
            groups.append([job])
    return groups


def _run_local(
    job_list: list[BatchJob], jobs: int, done: Callable[[BatchJob, dict[str, Any]], None], config: DmsConfig
) -> None:
    """``jobs`` spawned worker processes on this machine; a crashed worker's videos are reported failed. With
    ``lockstep_capable(config)`` each task is a group of videos run side by side (``run_lockstep_jobs``)."""
    size = config.pipeline.batch_videos if lockstep_capable(config) else 1
    groups = lockstep_groups(job_list, jobs, size)
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(jobs, len(groups)), mp_context=ctx, initializer=_worker_init) as ex:
        futures = {ex.submit(run_lockstep_jobs if size > 1 else run_job_list, g): g for g in groups}
        reported: set[cf.Future[list[dict[str, Any]]]] = set()

        def report(fut: cf.Future[list[dict[str, Any]]]) -> None:
            reported.add(fut)
            group = futures[fut]
            try:
                rows = fut.result()
            except Exception as exc:  # worker crashed (e.g. killed): report, keep going
                rows = [_failed_row(job, f"worker failed: {exc}") for job in group]
            for job, row in zip(group, rows, strict=True):
                done(job, row)

        try:
            for fut in cf.as_completed(futures):
                report(fut)
        except KeyboardInterrupt:
            # the queued videos are not started; those already handed to a worker finish (workers ignore
            # SIGINT) and are reported as what they are, so the table matches the folders on disk
            started = [f for f in futures if f not in reported and not f.cancel()]
            for fut in cf.as_completed(started):
                report(fut)
            raise


def _write_tables(
    folder: Path,
    out: Path,
    job_list: list[BatchJob],
    rows: dict[str, dict[str, Any]],
    jobs: int | str,
    wall: float,
    interrupted: bool,
    provenance: dict[str, Any],
) -> dict[str, Any]:
    ordered = [
        rows.get(j.video) or {**_failed_row(j, "not run (batch interrupted)"), "status": "not run"} for j in job_list
    ]
    frames = sum(int(r["frames_processed"] or 0) for r in ordered)
    # the throughput of this run: videos an earlier run completed (--resume) took no time here
    this_run = sum(int(r["frames_processed"] or 0) for r in ordered if r["reason"] != RESUMED)
    result = {
        "folder": str(folder),
        "jobs": jobs,
        "complete": not interrupted,
        "videos": len(ordered),
        "ok": sum(r["status"] == "ok" for r in ordered),
        "failed": sum(r["status"] == "failed" for r in ordered),
        "not_run": sum(r["status"] == "not run" for r in ordered),
        "resumed": sum(r["reason"] == RESUMED for r in ordered),
        "retried": sum(int(r.get("retries") or 0) > 0 for r in ordered),
        "wall_s": wall,
        "frames_processed": frames,
        "frames_this_run": this_run,
        "throughput_fps": this_run / wall if wall > 0 else None,
        "rows": ordered,
        "provenance": provenance,
    }
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(TABLE_COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in ordered:
        w.writerow({k: _csv_cell(r.get(k)) for k in TABLE_COLUMNS})
    try:  # a file name that is not valid UTF-8 (held as surrogate escapes) is written as its original bytes
        atomic_write(out / "batch_summary.csv", buf.getvalue().encode("utf-8", "surrogateescape"))
        atomic_write_json(out / "batch_summary.json", result)
    except OSError as exc:  # each video's own outputs are already written
        raise OutputWriteError(f"cannot write the batch table to {out}: {describe_os_error(exc)}") from None
    return result
