"""DmsConfig: the one typed configuration of the driver-monitoring pipeline, loaded from TOML.

The defaults live once, in the dataclasses (each setting with its unit and range): :class:`SourceConfig`
``[source]``, :class:`PipelineConfig` ``[pipeline]``, ``dms.face.FaceStageConfig`` ``[face]``,
``dms.state.temporal.TemporalConfig`` ``[temporal]``, ``dms.state.states_config.DriverStatesConfig`` ``[states]``
and :class:`EstimatorConfig` ``[estimator]``. A user file
(``--config PATH.toml``) and ``--set table.key=value`` override any subset through :mod:`control.infra.tomlconfig`:
a misspelt key, a wrong type or a value out of range is a one-line :class:`DmsError`.
``hmvfas dms --print-config`` prints :func:`config_to_toml`: every effective value with its unit, as TOML.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from control.infra.tomlconfig import load, section, setting, to_toml
from dms.errors import DmsError
from dms.state.states_config import DriverStatesConfig
from dms.state.temporal import TemporalConfig

if TYPE_CHECKING:
    from dms.face import FaceStageConfig
    from dms.state.states_config import DriverStatesConfig
    from dms.state.temporal import TemporalConfig

HEADER = (
    "HM-VFAS driver-monitoring configuration (hmvfas dms / vision / eval --config PATH.toml).\n"
    "Units in each comment as [unit]; ranges as [lo, hi]. Unknown tables or keys are rejected."
)


@dataclass(frozen=True)
class SourceConfig:
    """Video sources."""

    image_fps: float = setting(
        30.0, "nominal rate of an image folder (it carries no clock)", "frames/s", lo=0.0, lo_open=True
    )
    queue_size: int = setting(4, "recorded mode: frames decoded ahead (the decoder waits beyond that)", "frames", lo=1)
    live_queue_size: int = setting(
        1, "live mode: newest frames kept; older ones are dropped and counted", "frames", lo=1
    )
    camera_max_failures: int = setting(30, "consecutive failed camera reads before the camera source stops", lo=1)


@dataclass(frozen=True)
class PipelineConfig:
    """The pipeline process."""

    device: str = setting(
        "auto", "torch device of the face stage (--device overrides)", choices=("auto", "cpu", "cuda")
    )
    checkpoint_s: float = setting(
        2.0, "time between atomic rewrites of frames.csv, events.json, summary.json", "s", lo=0.0, lo_open=True
    )
    torch_threads: int = setting(1, "torch intra-op threads per pipeline process (0 = torch's default)", lo=0)
    face_mode: str = setting(
        "tracking",
        "tracking: follow the face ROI from the previous processed frame as MediaPipe does (the detector runs only"
        " to find a face; the fast default) | per_frame: every frame starts afresh (detector on every frame), so a"
        " live run matches a recorded run frame by frame",
        choices=("per_frame", "tracking"),
    )
    batch_frames: int = setting(
        16,
        "recorded files in per_frame mode: frames that go through the face networks together (1 = frame by frame;"
        " same results either way; memory ~2.5 MB per frame plus the frames)",
        "frames",
        lo=1,
        hi=256,
    )
    batch_videos: int = setting(
        1,
        "a folder of videos in tracking mode with the attention mesh: videos each worker runs side by side, their"
        " network calls batched across the videos (1 = one after another; same results either way; with the mesh"
        " as one native operator side by side gains nothing on one core: 0.99x, README)",
        "videos",
        lo=1,
        hi=64,
    )


@dataclass(frozen=True)
class EstimatorConfig:
    """The fuzzy reaction-time estimator."""

    rules: str = setting("", "fuzzy rule file (TOML); empty = the package's default rules (dms/fuzzy_rules.toml)")


def _default_face() -> FaceStageConfig:
    # lazy: loads OpenCV, torch (start-up time)
    from dms.face import FaceStageConfig

    return FaceStageConfig()


def _default_temporal() -> TemporalConfig:
    return TemporalConfig()


def _default_states() -> DriverStatesConfig:
    return DriverStatesConfig()


@dataclass(frozen=True)
class DmsConfig:
    source: SourceConfig = section(SourceConfig)
    pipeline: PipelineConfig = section(PipelineConfig)
    face: FaceStageConfig = section(_default_face, "face stage: detection, landmarks, tracking, driver choice")
    temporal: TemporalConfig = section(_default_temporal, "temporal driver state: times in s, angles in degrees")
    states: DriverStatesConfig = section(
        _default_states, "gaze, attention, driver states (distraction, fatigue, unresponsive), awareness, warnings"
    )
    estimator: EstimatorConfig = section(EstimatorConfig)

    @property
    def rules_path(self) -> Path | None:
        return Path(self.estimator.rules).expanduser() if self.estimator.rules else None


def load_config(
    path: str | Path | None = None, overrides: Sequence[str] | Mapping[str, Any] | None = None
) -> DmsConfig:
    """The dataclass defaults, then the TOML file at ``path`` (if given), then ``overrides``
    (``"table.key=value"`` strings as from ``--set``, or a ``{table: {key: value}}`` mapping)."""
    return load(DmsConfig(), DmsError, path, overrides)


def config_to_toml(cfg: DmsConfig) -> str:
    """Every effective value of ``cfg`` as commented TOML (``hmvfas dms --print-config``); loads back to ``cfg``."""
    return to_toml(cfg, HEADER)
