"""Where recordings go: .rrd files (written atomically), the native viewer, the web viewer, and the
multi-process plan of ``hmvfas run``.

One recording from two processes: ``RecordingHost`` (in the parent) fixes one recording id, starts the live
viewer once (web server bound to 127.0.0.1, or the native viewer) and hands each child a config with
(a) its own part file ``<final>.<role>.part.rrd`` with the shared recording id and (b) the viewer's gRPC URL.
``finish()`` merges the parts with ``rerun rrd optimize`` into the final file (same recording id, so it is one
recording; its chunks compacted) and removes the parts.

Compaction: the SDK's batcher cuts a chunk per entity at least every 200 ms, so an 11 s run of ~60 entities
wrote 2,310 chunks (6.3 MB); ``rerun rrd optimize`` (the same rows, merged into few large chunks) makes that
196 chunks and 3.2 MB in about a second, and the web viewer takes it in in 31-35 s instead of 77-552 s
(headless Chromium on a loaded 2-core machine, two pairs; bench/bench_rrd_load.py). Every file this package
writes is compacted on close (:func:`optimize_rrd`); when that fails the file is kept as written, with a warning.
"""

from __future__ import annotations

import ctypes
import logging
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any
from urllib.parse import quote

from bridge.errors import BridgeError
from bridge.recording.config import RecordingConfig
from control.infra.atomic import atomic_target, commit, temp_path_for

_log = logging.getLogger(__name__)
RRD_TMP_SUFFIX = ".tmp.rrd"  # rerun's file sink and ``rrd merge`` get a name that still ends in .rrd


def rerun_binary() -> str:
    """The real viewer binary shipped in the rerun-sdk wheel (not the Python wrapper, which spawns it)."""
    try:
        # lazy: loads rerun's viewer (heavy, optional)
        import rerun_cli
    except ImportError as exc:  # pragma: no cover - rerun-sdk is a dependency
        raise BridgeError("rerun-sdk is not installed (pip install rerun-sdk)") from exc
    binary = Path(rerun_cli.__file__).resolve().parent / "rerun"
    if binary.is_file():
        return str(binary)
    found = shutil.which("rerun")
    if found is None:
        raise BridgeError("the rerun viewer binary was not found")
    return found


def grpc_url(host: str, port: int) -> str:
    """The SDK URL of a viewer/proxy's gRPC endpoint."""
    return f"rerun+http://{host}:{port}/proxy"


def web_viewer_url(bind: str, web_port: int, grpc_port: int) -> str:
    """The browser URL that opens the web viewer connected to the proxy."""

    host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    return f"http://{host}:{web_port}/?url={quote(grpc_url(host, grpc_port), safe='')}"


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free right now on ``host`` (for tests and ``--rerun-*-port 0``)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:  # pragma: no cover - runs in the forked child
    """Linux: the web server gets SIGTERM when the process that started it dies (no orphan servers)."""
    try:

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _port_open(host: str, port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


class LiveViewer:
    """A viewer process we started: web viewer + gRPC proxy (``serve``) or the native viewer (``spawn``)."""

    def __init__(self, argv: Sequence[str], connect_host: str, grpc_port: int, web_url: str | None) -> None:
        self.argv = list(argv)
        self.is_web = web_url is not None
        self.grpc_port = grpc_port
        self.url = grpc_url(connect_host, grpc_port)
        self.web_url = web_url
        self._connect_host = connect_host
        self._proc: subprocess.Popen[bytes] | None = None
        self._log: Any = None  # the viewer's stderr goes to a temporary file (a pipe nobody reads would fill)

    @classmethod
    def serve_web(cls, bind: str, web_port: int, grpc_port: int, memory_limit: str = "2GiB",
                  files: Sequence[Path] = ()) -> LiveViewer:
        """The CLI web server honours ``--bind`` (the SDK's serve_grpc/serve_web_viewer bind 0.0.0.0).
        With ``files`` it serves those recordings (and still accepts live streams)."""
        web_port = web_port or free_port()
        grpc_port = grpc_port or free_port()
        argv = [rerun_binary(), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port),
                "--port", str(grpc_port), "--server-memory-limit", memory_limit, *map(str, files)]
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        return cls(argv, host, grpc_port, web_viewer_url(bind, web_port, grpc_port))

    @classmethod
    def native(cls, grpc_port: int) -> LiveViewer:
        grpc_port = grpc_port or free_port()
        argv = [rerun_binary(), "--port", str(grpc_port), "--expect-data-soon"]
        return cls(argv, "127.0.0.1", grpc_port, None)

    def start(self, timeout_s: float = 20.0) -> None:
        if _port_open(self._connect_host, self.grpc_port):
            raise BridgeError(f"port {self.grpc_port} is already in use; pick another with --rerun-grpc-port")
        env = dict(os.environ, RERUN_ANALYTICS="0")  # no telemetry banner or calls
        # the web server lives and dies with this process; a native viewer window stays open for the user
        self._log = tempfile.TemporaryFile()
        self._proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=self._log, env=env, start_new_session=True,
                                      preexec_fn=_die_with_parent if self.is_web else None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                self._log.seek(0)
                err = self._log.read().decode(errors="replace").strip()
                last = err.splitlines()[-1] if err else f"exit code {self._proc.returncode}"
                self.stop()
                raise BridgeError(f"the Rerun viewer did not start: {last}")
            if _port_open(self._connect_host, self.grpc_port):
                return
            time.sleep(0.05)
        self.stop()
        raise BridgeError(f"the Rerun viewer did not open port {self.grpc_port} within {timeout_s:.0f} s")

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def wait_until_interrupted(self) -> None:
        """Keep serving until Ctrl-C or SIGTERM (or until the viewer exits), then stop it. The process's own
        SIGINT/SIGTERM handlers (which may only set a flag) are replaced for the wait and restored after."""
        restore: list[tuple[int, Any]] = []

        def _interrupt(signum: int, frame: object) -> None:
            raise KeyboardInterrupt

        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                restore.append((signum, signal.signal(signum, _interrupt)))
        try:
            while self.running:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            for restored, handler in restore:
                signal.signal(restored, handler)
            self.stop()

    def stop(self, timeout_s: float = 5.0) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None


def start_viewer(config: RecordingConfig) -> LiveViewer | None:
    """Start the live viewer the config asks for (None when it streams to an existing one or to no viewer)."""
    if config.connect_url is not None:
        return None
    viewer: LiveViewer | None = None
    if config.serve:
        viewer = LiveViewer.serve_web(config.serve_bind, config.web_port, config.grpc_port)
    elif config.spawn:
        viewer = LiveViewer.native(config.grpc_port)
    if viewer is not None:
        viewer.start()
        where = viewer.web_url or f"the native viewer (port {viewer.grpc_port})"
        print(f"hmvfas: Rerun live view: {where}", file=sys.stderr, flush=True)
    return viewer


@dataclass
class OpenStream:
    """A RecordingStream with its sinks; ``close`` flushes everything and moves the .rrd into place."""

    stream: Any
    rrd_tmp: Path | None
    rrd_path: Path | None
    viewer: LiveViewer | None
    compact: bool = True

    def close(self, stop_viewer: bool = True) -> None:
        """Flush and close the sinks. A web viewer this process started is stopped unless ``stop_viewer``
        is False (then call ``viewer.wait_until_interrupted()``); a native viewer window is left open."""
        try:
            self.stream.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # e.g. the live viewer went away: the file sink still gets everything
            _log.warning("Rerun: %s", exc)
        finally:
            self.stream.disconnect()
            if self.rrd_tmp is not None and self.rrd_path is not None and self.rrd_tmp.exists():
                if not self.compact or not _compact_into(self.rrd_tmp, self.rrd_path):
                    commit(self.rrd_tmp, self.rrd_path)
            if stop_viewer and self.viewer is not None and self.viewer.is_web:
                self.viewer.stop()


def open_stream(config: RecordingConfig, blueprint: Any | None = None) -> OpenStream:
    """Create the config's RecordingStream (never the global one) with all its sinks."""
    # lazy: loads rerun (heavy, optional)
    import rerun as rr

    if config.rrd_path is not None:
        folder = config.rrd_path.parent
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BridgeError(f"cannot create the folder of {config.rrd_path}: {exc.strerror}") from exc
        if not os.access(folder, os.W_OK):
            raise BridgeError(f"cannot write the recording {config.rrd_path}: folder not writable")
    viewer = start_viewer(config)
    url = config.connect_url or (viewer.url if viewer is not None else None)
    stream = rr.RecordingStream(config.application_id, recording_id=config.recording_id)
    sinks: list[Any] = []
    tmp: Path | None = None
    if config.rrd_path is not None:
        tmp = temp_path_for(config.rrd_path, suffix=RRD_TMP_SUFFIX)
        sinks.append(rr.FileSink(str(tmp)))
    if url is not None:
        sinks.append(rr.GrpcSink(url))
    if sinks:
        stream.set_sinks(*sinks, default_blueprint=blueprint if config.send_blueprint else None)
    return OpenStream(stream=stream, rrd_tmp=tmp, rrd_path=config.rrd_path, viewer=viewer, compact=config.compact)


OPTIMIZE_PROFILE = "live"  # `rerun rrd optimize --profile`: chunks sized for the viewer (the other: object-store)


def optimize_rrd(parts: Sequence[Path], out: Path) -> Path:
    """Merge .rrd files into ``out`` atomically, their chunks compacted, with ``rerun rrd optimize`` (one
    recording id: one recording; the rows are unchanged). A part cut short by a killed process is read as far
    as it goes (``--continue-on-error``)."""
    existing = [p for p in parts if p.exists() and p.stat().st_size > 0]
    if not existing:
        raise BridgeError(f"no recording parts to merge into {out}")
    with atomic_target(out, suffix=RRD_TMP_SUFFIX) as tmp:
        argv = [rerun_binary(), "rrd", "optimize", "--profile", OPTIMIZE_PROFILE, "--continue-on-error",
                *map(str, existing), "-o", str(tmp)]
        proc = subprocess.run(argv, capture_output=True, text=True, env=dict(os.environ, RERUN_ANALYTICS="0"))
        if proc.returncode != 0 or not tmp.exists():
            tail = (proc.stderr.strip().splitlines() or ["unknown error"])[-1]
            raise BridgeError(f"merging the recording parts failed: {tail}")
    return out


def _compact_into(tmp: Path, final: Path) -> bool:
    """Compact the closed file ``tmp`` into ``final`` and remove ``tmp``; False (``tmp`` left for the caller to
    commit as it is, after one warning) when that fails."""
    try:
        optimize_rrd([tmp], final)
    except (BridgeError, OSError) as exc:
        _log.warning("Rerun: kept %s uncompacted (%s)", final, exc)
        return False
    tmp.unlink(missing_ok=True)
    return True


class RecordingHost:
    """The parent side of a multi-process recording (``hmvfas run``): one id, one viewer, one final file.

    Usage::

        with RecordingHost(config) as host:
            argv_v = [..., *host.child_argv("vision")]
            argv_c = [..., *host.child_argv("control")]
            ... run both children to completion (or Ctrl-C) ...
            host.wait_while_serving()   # optional: keep the web viewer up until Ctrl-C
        # on exit: parts merged into config.rrd_path, the web viewer stopped
    """

    def __init__(self, config: RecordingConfig) -> None:
        self.config = config.with_recording_id()
        self.viewer: LiveViewer | None = None
        self._roles: list[str] = []
        self._finished = False

    @property
    def recording_id(self) -> str:
        assert self.config.recording_id is not None
        return self.config.recording_id

    def start(self) -> RecordingHost:
        self.viewer = start_viewer(self.config)
        return self

    def part_path(self, role: str) -> Path | None:
        path = self.config.rrd_path
        return None if path is None else path.with_name(f"{path.stem}.{role}.part.rrd")

    def child_config(self, role: str) -> RecordingConfig:
        """The config a child process with ``role`` ("vision", "control") records with."""
        if role not in self._roles:
            self._roles.append(role)
        url = self.config.connect_url or (self.viewer.url if self.viewer is not None else None)
        return replace(self.config, rrd_path=self.part_path(role), spawn=False, serve=False, connect_url=url,
                       compact=False)

    def child_argv(self, role: str) -> list[str]:
        """Command-line flags for a child started with ``add_rerun_arguments`` flags."""
        c = self.child_config(role)
        argv: list[str] = ["--rerun-recording-id", self.recording_id]
        if c.rrd_path is not None:
            argv += ["--rerun", str(c.rrd_path)]
        if c.connect_url is not None:
            argv += ["--rerun-connect", c.connect_url]
        if c.rrd_path is not None and not c.compact:
            argv.append("--rerun-part")
        if not c.frames:
            argv.append("--no-frames")
        if c.blur_faces:
            argv.append("--blur-faces")
        argv += ["--rerun-jpeg-quality", str(c.jpeg_quality), "--rerun-queue", str(c.queue_size)]
        return argv

    def finish(self) -> Path | None:
        """Merge the children's part files into the final .rrd (None when no file was asked for).
        Idempotent: later calls return the merged file."""
        final = self.config.rrd_path
        if final is None or self._finished:
            return final
        parts: list[Path] = []
        leftovers: list[Path] = []
        for role in self._roles:
            part = self.part_path(role)
            assert part is not None
            unfinished = sorted(part.parent.glob(f".{part.stem}.*.tmp.rrd"), key=lambda p: p.stat().st_mtime)
            leftovers += unfinished
            if part.exists():
                parts.append(part)
            elif unfinished:  # the process was killed before it closed its part: keep what it wrote
                print(f"hmvfas: the {role} process did not close its recording; merging what it wrote",
                      file=sys.stderr, flush=True)
                parts.append(unfinished[-1])
        optimize_rrd(parts, final)
        for p in {*parts, *leftovers}:
            p.unlink(missing_ok=True)
        self._finished = True
        return final

    def wait_while_serving(self) -> None:
        """With a web viewer: keep it serving until Ctrl-C. Otherwise return at once."""
        if self.viewer is not None and self.viewer.is_web:
            print(f"hmvfas: still serving the recording at {self.viewer.web_url} (Ctrl-C to stop)",
                  file=sys.stderr, flush=True)
            self.viewer.wait_until_interrupted()

    def stop(self) -> None:
        """Stop the web viewer (a native viewer window stays open for the user)."""
        if self.viewer is not None and self.viewer.is_web:
            self.viewer.stop()
        self.viewer = None

    def __enter__(self) -> RecordingHost:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        try:
            self.finish()
        except BridgeError:
            if exc_type is None or issubclass(exc_type, KeyboardInterrupt):
                raise  # otherwise the error that ended the run is the one to report
        finally:
            self.stop()
