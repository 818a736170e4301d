"""Run batch jobs on a Dask cluster (``hmvfas dms FOLDER --cluster SPEC``).

Dask (``dask.distributed``, the optional extra ``hmvfas[cluster]``) does the scheduling across hosts: one task
per video, a task whose worker dies is rescheduled on another worker by the scheduler (up to
``distributed.scheduler.allowed-failures`` times, 3 by default; then the video is reported failed with the
reason). Each worker process builds its face networks once and reuses them for every video it gets
(:func:`dms.batch.run.run_job`), so per-video state never crosses tasks.

``SPEC`` is one of

- ``local:N``: a ``LocalCluster`` of N single-threaded worker processes on this machine, scheduler on
  127.0.0.1, no dashboard unless ``dashboard`` (``--dashboard``: 127.0.0.1:8787, needs bokeh), started and stopped
  with the batch;
- ``tcp://HOST:PORT`` (or ``tls://``): an existing scheduler (``dask scheduler`` + ``dask worker`` on each host);
  TLS and its certificates come from Dask's own configuration (``distributed.comm.tls.*``);
- ``PATH.json``: a scheduler file written by ``dask scheduler --scheduler-file PATH`` (shared file systems,
  Slurm via dask-jobqueue).

Paths: every path a task receives is absolute (the client resolves them before submitting), and each task first
checks, on its worker, that it sees the input video and the batch's output folder (a marker file the client
wrote there): a worker on a host without the shared file system fails each video with one line naming the
worker and the path, instead of writing its results to its own disk. Dask's own loggers stay at WARNING unless
the root logger is at DEBUG (``hmvfas -v``).
"""

from __future__ import annotations

import logging
import os
import re
import socket
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dms.errors import DmsError

if TYPE_CHECKING:
    from dms.batch.job import BatchJob

INSTALL_HINT = "the Dask cluster needs the optional extra: pip install 'hmvfas[cluster]' (dask + distributed)"
DASHBOARD_ADDRESS = "127.0.0.1:8787"
# the loggers Dask configures on import (distributed at INFO): quiet unless hmvfas -v
DASK_LOGGERS: tuple[str, ...] = ("distributed", "dask", "tornado", "bokeh")
MARKER_PREFIX = ".hmvfas-batch-"


@dataclass(frozen=True)
class ClusterSpec:
    """Where the batch runs: ``kind`` is "local" (``workers`` processes), "address" or "scheduler_file"."""

    kind: str
    workers: int = 0
    address: str = ""
    scheduler_file: str = ""

    def describe(self) -> str:
        if self.kind == "local":
            return f"local Dask cluster, {self.workers} worker process(es)"
        if self.kind == "address":
            return f"Dask scheduler {self.address}"
        return f"Dask scheduler file {self.scheduler_file}"


_ADDRESS = re.compile(r"^(tcp|tls|ucx|inproc)://[^\s/]+(:\d+)?/?$")


def parse_cluster_spec(text: str) -> ClusterSpec:
    """``local:N`` | ``tcp://HOST:PORT`` | ``tls://HOST:PORT`` | ``PATH.json``; DmsError (one line) otherwise."""
    spec = text.strip()
    if spec.startswith("local:"):
        count = spec.removeprefix("local:")
        if not count.isdigit() or int(count) < 1:
            raise DmsError(f"--cluster local:N needs a worker count N >= 1, got {text!r}")
        return ClusterSpec("local", workers=int(count))
    if "://" in spec:
        if not _ADDRESS.match(spec):
            raise DmsError(f"--cluster: not a scheduler address {text!r} (use tcp://HOST:PORT or tls://HOST:PORT)")
        return ClusterSpec("address", address=spec.rstrip("/"))
    if spec.endswith(".json"):
        if not Path(spec).is_file():
            raise DmsError(f"--cluster: no such scheduler file: {spec}")
        return ClusterSpec("scheduler_file", scheduler_file=spec)
    raise DmsError(f"--cluster: expected local:N, tcp://HOST:PORT or a scheduler .json file, got {text!r}")


def _distributed() -> Any:
    try:
        # lazy: loads dask (heavy, optional)
        import distributed
    except ImportError as exc:
        raise DmsError(INSTALL_HINT) from exc
    return distributed


def dask_log_level(root_level: int) -> int:
    """The level of Dask's loggers for the effective hmvfas verbosity: INFO with ``-v`` (root at DEBUG), else
    WARNING (its INFO lines, ~36 per LocalCluster, are not the user's business)."""
    return logging.INFO if root_level <= logging.DEBUG else logging.WARNING


@contextmanager
def _dask_logging(level: int) -> Iterator[None]:
    """Dask's loggers at ``level`` for the block, restored after (logger levels are process-wide)."""
    loggers = [logging.getLogger(name) for name in DASK_LOGGERS]
    before = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(max(level, lg.level) if lg.name in ("tornado", "bokeh") else level)
    try:
        yield
    finally:
        for lg, old in zip(loggers, before, strict=True):
            lg.setLevel(old)


@contextmanager
def open_client(spec: ClusterSpec, *, timeout_s: float = 30.0, dashboard: bool = False) -> Iterator[Any]:
    """A ``distributed.Client`` for ``spec`` (a LocalCluster is created and closed with it). ``dashboard``: the
    LocalCluster serves Dask's dashboard on 127.0.0.1:8787 (needs bokeh); otherwise its scheduler has no
    dashboard and its HTTP endpoint (health, metrics) listens on an ephemeral loopback port, never 8787."""
    distributed = _distributed()
    level = dask_log_level(logging.getLogger().getEffectiveLevel())
    with _dask_logging(level):
        cluster = None
        try:
            if spec.kind == "local":
                if dashboard:
                    require_bokeh()
                cluster = distributed.LocalCluster(
                    n_workers=spec.workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=DASHBOARD_ADDRESS if dashboard else None,
                    # dashboard_address=None alone still binds the scheduler's HTTP server to port 8787
                    scheduler_kwargs=None if dashboard else {"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                    silence_logs=level,
                )
                client = distributed.Client(cluster, timeout=timeout_s)
            elif spec.kind == "address":
                client = distributed.Client(spec.address, timeout=timeout_s)
            else:
                client = distributed.Client(scheduler_file=spec.scheduler_file, timeout=timeout_s)
        except (OSError, TimeoutError) as exc:
            if cluster is not None:
                cluster.close()
            raise DmsError(f"cannot reach the {spec.describe()}: {exc}") from exc
        if dashboard:
            logging.getLogger(__name__).info("Dask dashboard: %s", client.dashboard_link)
        try:
            yield client
        finally:
            client.close()
            if cluster is not None:
                cluster.close()


def require_bokeh() -> None:
    """DmsError (one line) unless bokeh, which Dask's dashboard needs, is installed."""
    try:
        # lazy: bokeh, optional (only --dashboard needs it)
        import bokeh  # noqa: F401
    except ImportError as exc:
        raise DmsError(
            "--dashboard needs bokeh (pip install 'bokeh>=3.1'); Dask serves no dashboard without it"
        ) from exc


def absolute_job(job: BatchJob, marker: str) -> BatchJob:
    """``job`` with its video and output folder as absolute paths (lexically normalised, symlinks kept: the same
    text must name the same file on every host) and the batch's ``marker`` file."""
    return replace(job, video=os.path.abspath(job.video), out_dir=os.path.abspath(job.out_dir), marker=marker)


def worker_sight_problem(job: BatchJob, where: str) -> str | None:
    """Why the worker ``where`` cannot run ``job`` on the client's files (the input video, or the batch's output
    folder, identified by its marker file, is not visible here), in one line; None when it sees both."""
    hint = "the cluster needs the same paths on every host (a shared file system; see README, Batches)"
    if not os.path.isfile(job.video):
        return f"worker {where} cannot see the input {job.video}: {hint}"
    if job.marker and not os.path.isfile(job.marker):
        return f"worker {where} cannot see the output folder {os.path.dirname(job.marker)}: {hint}"
    return None


def run_task(
    run: Callable[[BatchJob], dict[str, Any]], failed_row: Callable[[BatchJob, str], dict[str, Any]], job: BatchJob
) -> dict[str, Any]:
    """One Dask task (runs on a worker): the sight check, then ``run(job)``."""
    try:
        # lazy: loads dask (heavy, optional)
        from distributed import get_worker

        where = f"{get_worker().address} ({socket.gethostname()})"
    except (ImportError, ValueError):
        where = socket.gethostname()
    problem = worker_sight_problem(job, where)
    return failed_row(job, problem) if problem is not None else run(job)


def _suspicious(key: str, dask_scheduler: Any = None) -> int:
    """How many workers died while running task ``key`` (runs on the scheduler)."""
    ts = dask_scheduler.tasks.get(key) if dask_scheduler is not None else None
    return int(getattr(ts, "suspicious", 0) or 0)


def run_on_cluster(
    jobs: list[BatchJob],
    spec: ClusterSpec,
    run: Callable[[BatchJob], dict[str, Any]],
    failed_row: Callable[[BatchJob, str], dict[str, Any]],
    on_row: Callable[[BatchJob, dict[str, Any]], None],
    *,
    dashboard: bool = False,
) -> None:
    """Submit one task per job and call ``on_row(job, row)`` as each finishes (in completion order).

    The jobs' paths must be absolute (:func:`absolute_job`). ``run`` never raises for a bad video; an exception
    here is the cluster's (a worker that died too often: ``KilledWorker``), reported through ``failed_row``. A
    row whose task was restarted after its worker died gets ``retries`` (the scheduler's count). Ctrl-C cancels
    the queued tasks and re-raises.
    """
    distributed = _distributed()
    with open_client(spec, dashboard=dashboard) as client:
        futures = {}
        for index, job in enumerate(jobs):
            # a stable, unique key per video: the dashboard and the scheduler's logs name the video
            fut = client.submit(
                run_task, run, failed_row, job, key=f"hmvfas-dms-{index}-{Path(job.video).name}", pure=False
            )
            futures[fut] = job
        try:
            for fut in distributed.as_completed(list(futures)):
                job = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:
                    row = failed_row(job, f"worker failed: {type(exc).__name__}: {exc}")
                try:
                    row["retries"] = client.run_on_scheduler(_suspicious, fut.key)
                except (OSError, TimeoutError):
                    pass  # the count is informative; the result stands
                on_row(job, row)
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise
