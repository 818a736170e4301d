"""One video of a batch as a job record: what a local worker or a Dask task receives (picklable, immutable)."""

from __future__ import annotations

from dataclasses import dataclass

from control.infra.provenance import Invocation
from dms.config import DmsConfig


@dataclass(frozen=True)
class BatchJob:
    """One video of a batch: ``name`` is its path relative to the batch folder (POSIX separators)."""

    video: str
    out_dir: str
    config: DmsConfig
    device: str | None
    name: str = ""
    frames_format: str = "csv"  # "csv" | "parquet" (see dms.columnar)
    landmarks: bool = False  # also write landmarks.parquet
    invocation: Invocation | None = None  # the command line's config file and --set overrides (provenance)
    marker: str = ""  # cluster runs: a file the client wrote in the batch's output folder (a worker must see it)
