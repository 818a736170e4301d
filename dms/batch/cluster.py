"""Run batch jobs on a Dask cluster (``hmvfas dms FOLDER --cluster SPEC``).

Dask (``dask.distributed``, the optional extra ``hmvfas[cluster]``) does the scheduling across hosts: one task
per video, a task whose worker dies is rescheduled on another worker by the scheduler (up to
``distributed.scheduler.allowed-failures`` times, 3 by default; then the video is reported failed with the
reason). Each worker process builds its face networks once and reuses them for every video it gets
(:func:`dms.batch.run.run_job`), so per-video state never crosses tasks.

``SPEC`` is one of

- ``local:N``: a ``LocalCluster`` of N single-threaded worker processes on this machine, scheduler on
  127.0.0.1, no dashboard (started and stopped with the batch);
- ``tcp://HOST:PORT`` (or ``tls://``): an existing scheduler (``dask scheduler`` + ``dask worker`` on each host);
  TLS and its certificates come from Dask's own configuration (``distributed.comm.tls.*``);
- ``PATH.json``: a scheduler file written by ``dask scheduler --scheduler-file PATH`` (shared file systems,
  Slurm via dask-jobqueue).
"""

from __future__ import annotations

import logging
import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dms.errors import DmsError

if TYPE_CHECKING:
    from dms.batch.job import BatchJob

INSTALL_HINT = "the Dask cluster needs the optional extra: pip install 'hmvfas[cluster]' (dask + distributed)"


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


@contextmanager
def open_client(spec: ClusterSpec, *, timeout_s: float = 30.0) -> Iterator[Any]:
    """A ``distributed.Client`` for ``spec`` (a LocalCluster is created and closed with it)."""
    distributed = _distributed()
    cluster = None
    try:
        if spec.kind == "local":
            cluster = distributed.LocalCluster(
                n_workers=spec.workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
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
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_on_cluster(
    jobs: list[BatchJob],
    spec: ClusterSpec,
    run: Callable[[BatchJob], dict[str, Any]],
    failed_row: Callable[[BatchJob, str], dict[str, Any]],
    on_row: Callable[[BatchJob, dict[str, Any]], None],
) -> None:
    """Submit one task per job and call ``on_row(job, row)`` as each finishes (in completion order).

    ``run`` never raises for a bad video; an exception here is the cluster's (a worker that died too often:
    ``KilledWorker``), reported through ``failed_row``. Ctrl-C cancels the queued tasks and re-raises.
    """
    distributed = _distributed()
    with open_client(spec) as client:
        futures = {}
        for index, job in enumerate(jobs):
            # a stable, unique key per video: the dashboard and the scheduler's logs name the video
            fut = client.submit(run, job, key=f"hmvfas-dms-{index}-{Path(job.video).name}", pure=False)
            futures[fut] = job
        try:
            for fut in distributed.as_completed(list(futures)):
                job = futures[fut]
                try:
                    row = fut.result()
                except Exception as exc:
                    row = failed_row(job, f"worker failed: {type(exc).__name__}: {exc}")
                on_row(job, row)
        except KeyboardInterrupt:
            client.cancel(list(futures))
            raise
