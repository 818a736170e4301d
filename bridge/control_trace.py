"""``control_trace.csv``: one row per controller step (the control_state message fields), streamed.

:class:`TraceWriter` writes each row as the step finishes into a hidden work file beside the trace
(``.control_trace.csv.<pid>.<random>.work``) and commits it atomically at the end (fsync, ``os.replace``:
:mod:`control.infra.atomic`), so the controller keeps no step history however long it runs. A reader sees
no trace or the complete one. Floats are written as ``repr`` (they read back bit-identical).

A failed write (disk full, permission, vanished folder) never stops the control loop: the writer stops
writing, logs one line, and :meth:`TraceWriter.close` raises :class:`~control.infra.outputs.OutputWriteError`
naming the work file, which is kept with every row written before the failure.
"""

from __future__ import annotations

import csv
import io
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import fields
from pathlib import Path
from typing import Any

from bridge.schema import ControlStateMsg
from control.infra.atomic import commit, temp_path_for
from control.infra.outputs import OutputWriteError, count_complete_rows, describe_os_error

log = logging.getLogger("hmvfas.controller")

TRACE_FIELDS = tuple(f.name for f in fields(ControlStateMsg) if f.name not in ("vehicle", "gains"))


def trace_header(gain_names: Iterable[str]) -> list[str]:
    return [*TRACE_FIELDS, *(f"gain_{g}" for g in sorted(gain_names))]


def trace_row(msg: ControlStateMsg, gain_names: Sequence[str]) -> list[Any]:
    """One row; ``gain_names`` sorted, as in the header (a gain the message lacks reads ``nan``)."""
    vals = [getattr(msg, n) for n in TRACE_FIELDS]
    return [
        *("" if v is None else (repr(v) if isinstance(v, float) else v) for v in vals),  # round-trip exact
        *(repr(float(msg.gains.get(g, math.nan))) for g in gain_names),
    ]


def trace_csv(rows: Sequence[ControlStateMsg]) -> str:
    """The whole trace of ``rows`` as text (the gain columns are those any row has)."""
    names = sorted({g for r in rows for g in r.gains})
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(trace_header(names))
    for r in rows:
        w.writerow(trace_row(r, names))
    return buf.getvalue()


class TraceWriter:
    """Streams rows to ``path``'s work file; ``close()`` commits it. ``gain_names``: the controller's gains."""

    def __init__(self, path: Path, gain_names: Iterable[str]) -> None:
        self.path = Path(path)
        self.gains = sorted(gain_names)
        self.rows = 0
        self.error: OSError | None = None
        self.work = temp_path_for(self.path, ".work")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: io.TextIOWrapper | None = self.work.open("x", newline="", encoding="utf-8")
        except OSError as exc:
            raise OutputWriteError(f"cannot write {self.path}: {describe_os_error(exc)}") from None
        self._csv = csv.writer(self._fh, lineterminator="\n")
        self._guard(lambda: self._csv.writerow(trace_header(self.gains)))

    def _guard(self, write: Any) -> None:
        if self.error is not None:
            return
        try:
            write()
        except OSError as exc:
            self.error = exc
            log.error(
                "cannot write %s: %s; the control loop goes on, the trace stops (rows so far kept in %s)",
                self.path.name,
                describe_os_error(exc),
                self.work,
            )

    def write(self, msg: ControlStateMsg) -> None:
        if self._fh is None:
            raise ValueError("trace writer closed")
        self._guard(lambda: self._csv.writerow(trace_row(msg, self.gains)))
        if self.error is None:
            self.rows += 1

    def __call__(self, msg: ControlStateMsg) -> None:
        self.write(msg)

    def close(self) -> Path:
        """Commit the trace onto ``path``; after a failed write keep the work file and raise
        :class:`OutputWriteError` (one line)."""
        fh, self._fh = self._fh, None
        if fh is not None:
            self._guard(fh.flush)
            try:
                fh.close()
            except OSError as exc:
                self.error = self.error or exc
        if self.error is None:
            try:
                commit(self.work, self.path)
                return self.path
            except OSError as exc:
                self.error = exc
        kept = f"{count_complete_rows(self.work)} rows kept in {self.work}" if self.work.exists() else "no rows kept"
        raise OutputWriteError(f"cannot write {self.path}: {describe_os_error(self.error)} ({kept})")

    def discard(self) -> None:
        """Remove the work file (a run that never started)."""
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self.work.unlink(missing_ok=True)
