"""Recording configuration: where and how a process logs to Rerun.

Every process that logs to Rerun takes the same ``--rerun*`` flags (``bridge.cli.arguments``, the CLI layer)
and gets one ``RecordingConfig`` (``bridge.cli.options.recording_config``). ``hmvfas run`` adds
two hidden flags when it starts its children (``--rerun-recording-id``, ``--rerun-connect``) so both processes
write into one recording.
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

from bridge.errors import BridgeError

QueuePolicy = Literal["drop", "block"]

DEFAULT_APPLICATION_ID = "hmvfas"
DEFAULT_JPEG_QUALITY = 80  # 0 = log raw (uncompressed) images
DEFAULT_QUEUE_SIZE = 64  # items between the hot path and the logging worker
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


@dataclass(frozen=True)
class RecordingConfig:
    """Where and how a process logs to Rerun.

    Sinks (any combination; none = recording disabled):
      ``rrd_path``  write a ``.rrd`` file (atomically: a temporary file renamed on close);
      ``spawn``     start the native viewer and stream to it;
      ``serve``     serve the web viewer on ``serve_bind`` (``web_port``) with a gRPC proxy (``grpc_port``);
      ``connect_url`` stream to an already running gRPC proxy (set by ``hmvfas run`` for its children).
    Privacy: ``frames=False`` logs everything but the camera images; ``blur_faces`` blurs the face region
    (the whole frame when no face was found) before encoding. ``compact``: on close, the file's chunks are
    merged (``rerun rrd optimize``: the SDK cuts a chunk per entity every 200 ms); off for the part files of
    ``hmvfas run``'s children, which the parent compacts when it merges them.
    """

    rrd_path: Path | None = None
    spawn: bool = False
    serve: bool = False
    serve_bind: str = "127.0.0.1"
    web_port: int = DEFAULT_WEB_PORT
    grpc_port: int = DEFAULT_GRPC_PORT
    connect_url: str | None = None
    recording_id: str | None = None
    application_id: str = DEFAULT_APPLICATION_ID
    frames: bool = True
    blur_faces: bool = False
    jpeg_quality: int = DEFAULT_JPEG_QUALITY
    queue_size: int = DEFAULT_QUEUE_SIZE
    queue_policy: QueuePolicy = "drop"
    send_blueprint: bool = True
    compact: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.jpeg_quality <= 100:
            raise BridgeError(f"--rerun-jpeg-quality must be in 0..100, got {self.jpeg_quality}")
        if self.queue_size < 2:
            raise BridgeError(f"--rerun-queue must be at least 2, got {self.queue_size}")
        if self.queue_policy not in ("drop", "block"):
            raise BridgeError(f"queue policy must be 'drop' or 'block', got {self.queue_policy!r}")
        for name, port in (("--rerun-web-port", self.web_port), ("--rerun-grpc-port", self.grpc_port)):
            if not 0 <= port <= 65535:
                raise BridgeError(f"{name} must be a TCP port (0..65535), got {port}")
        if self.rrd_path is not None and self.rrd_path.suffix != ".rrd":
            raise BridgeError(f"--rerun expects a path ending in .rrd, got {self.rrd_path}")

    @property
    def enabled(self) -> bool:
        return self.rrd_path is not None or self.spawn or self.serve or self.connect_url is not None

    def with_recording_id(self) -> RecordingConfig:
        """This config with a recording id (a fresh one when unset), so several processes can share it."""
        if self.recording_id:
            return self
        return replace(self, recording_id=f"hmvfas-{uuid.uuid4().hex[:12]}")
