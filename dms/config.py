"""DmsConfig: the one typed configuration of the driver-monitoring pipeline, loaded from TOML.

``dms/defaults.toml`` documents every default. A user file (``--config PATH.toml``) overrides any subset;
tables and keys are checked against the dataclasses, so a misspelt key is an error, not silently ignored.

Tables: ``[source]`` (:class:`SourceConfig`), ``[pipeline]`` (:class:`PipelineConfig`), ``[face]``
(``dms.face.FaceStageConfig``), ``[temporal]`` (``dms.temporal.TemporalConfig``), ``[estimator]``
(:class:`EstimatorConfig`).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dms.errors import DmsError

if TYPE_CHECKING:
    from dms.face import FaceStageConfig
    from dms.temporal import TemporalConfig

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


@dataclass(frozen=True)
class SourceConfig:
    image_fps: float = 30.0  # nominal rate of an image folder (it carries no clock), frames/s
    queue_size: int = 4  # frames decoded ahead in recorded mode (back-pressure beyond that)
    live_queue_size: int = 1  # newest frames kept in live mode (older ones are dropped and counted)
    camera_max_failures: int = 30  # consecutive failed camera reads before the source stops


@dataclass(frozen=True)
class PipelineConfig:
    device: str = "auto"  # torch device for the face stage: auto | cpu | cuda
    checkpoint_s: float = 2.0  # seconds between atomic rewrites of frames.csv / events.json / summary.json
    torch_threads: int = 1  # intra-op threads per pipeline process (0 = torch's default)
    # tracking: MediaPipe-style ROI tracking from the previous processed frame (the detector runs only to find a
    # face) | per_frame: every frame starts afresh (detector on every frame), so a live run matches a recorded
    # run frame by frame
    face_mode: str = "tracking"


@dataclass(frozen=True)
class EstimatorConfig:
    rules: str = ""  # fuzzy rule file (TOML); empty = the package's default rules


def _default_face() -> Any:
    from dms.face import FaceStageConfig

    return FaceStageConfig()


def _default_temporal() -> Any:
    from dms.temporal import TemporalConfig

    return TemporalConfig()


@dataclass(frozen=True)
class DmsConfig:
    source: SourceConfig = field(default_factory=SourceConfig)
    pipeline: PipelineConfig = field(default_factory=PipelineConfig)
    face: FaceStageConfig = field(default_factory=_default_face)
    temporal: TemporalConfig = field(default_factory=_default_temporal)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    @property
    def rules_path(self) -> Path | None:
        return Path(self.estimator.rules).expanduser() if self.estimator.rules else None


def _coerce(value: Any, default: Any, where: str) -> Any:
    """Check ``value`` against the type of the dataclass default and convert lists to tuples."""
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise DmsError(f"{where} must be true or false, got {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise DmsError(f"{where} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise DmsError(f"{where} must be a finite number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise DmsError(f"{where} must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list | tuple):
            raise DmsError(f"{where} must be an array, got {value!r}")
        if default:
            return tuple(_coerce(v, default[0], f"{where}[{i}]") for i, v in enumerate(value))
        return tuple(value)
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        if not isinstance(value, Mapping):
            raise DmsError(f"{where} must be a table, got {value!r}")
        return _override(default, value, where)
    return value  # None defaults and other types are taken as given


def _override(base: Any, table: Mapping[str, Any], where: str) -> Any:
    names = {f.name for f in dataclasses.fields(base)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise DmsError(
            f"unknown key(s) in [{where}]: {', '.join(unknown)} (known: {', '.join(sorted(names))})"
        )
    changes = {k: _coerce(v, getattr(base, k), f"{where}.{k}") for k, v in table.items()}
    try:
        return dataclasses.replace(base, **changes)
    except (TypeError, ValueError) as exc:
        raise DmsError(f"invalid [{where}]: {exc}") from exc


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise DmsError(f"config file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise DmsError(f"invalid TOML in {path}: {exc}") from exc
    except OSError as exc:
        raise DmsError(f"cannot read config {path}: {exc.strerror}") from exc


def config_from_mapping(
    data: Mapping[str, Any], base: DmsConfig | None = None, where: str = "config"
) -> DmsConfig:
    """Apply a parsed TOML mapping over ``base`` (the dataclass defaults when None)."""
    cfg = base if base is not None else DmsConfig()
    tables = {f.name for f in dataclasses.fields(DmsConfig)}
    unknown = sorted(set(data) - tables)
    if unknown:
        raise DmsError(
            f"unknown table(s) in {where}: {', '.join(unknown)} (known: {', '.join(sorted(tables))})"
        )
    changes: dict[str, Any] = {}
    for name, table in data.items():
        if not isinstance(table, Mapping):
            raise DmsError(f"[{name}] in {where} must be a table")
        changes[name] = _override(getattr(cfg, name), table, name)
    cfg = dataclasses.replace(cfg, **changes)
    validate(cfg)
    return cfg


def validate(cfg: DmsConfig) -> None:
    s, p = cfg.source, cfg.pipeline
    if not s.image_fps > 0:
        raise DmsError(f"source.image_fps must be > 0, got {s.image_fps}")
    if s.queue_size < 1 or s.live_queue_size < 1:
        raise DmsError("source.queue_size and source.live_queue_size must be >= 1")
    if s.camera_max_failures < 1:
        raise DmsError("source.camera_max_failures must be >= 1")
    if p.device not in ("auto", "cpu", "cuda"):
        raise DmsError(f"pipeline.device must be auto, cpu or cuda, got {p.device!r}")
    if p.face_mode not in ("per_frame", "tracking"):
        raise DmsError(f"pipeline.face_mode must be per_frame or tracking, got {p.face_mode!r}")
    if not p.checkpoint_s > 0:
        raise DmsError(f"pipeline.checkpoint_s must be > 0, got {p.checkpoint_s}")
    if p.torch_threads < 0:
        raise DmsError(f"pipeline.torch_threads must be >= 0, got {p.torch_threads}")


def load_config(path: str | Path | None = None) -> DmsConfig:
    """The packaged defaults, overridden by ``path`` (a TOML file) when given."""
    cfg = config_from_mapping(_read_toml(DEFAULTS_PATH), where=str(DEFAULTS_PATH))
    if path is not None:
        p = Path(path).expanduser()
        cfg = config_from_mapping(_read_toml(p), base=cfg, where=str(p))
    return cfg


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '""'
    return repr(v)


def config_to_toml(cfg: DmsConfig) -> str:
    """Every effective value of ``cfg`` as TOML (``hmvfas dms --print-config``); loads back to ``cfg``."""
    lines: list[str] = []
    for f in dataclasses.fields(cfg):
        lines.append(f"[{f.name}]")
        table = getattr(cfg, f.name)
        for g in dataclasses.fields(table):
            lines.append(f"{g.name} = {_toml_value(getattr(table, g.name))}")
        lines.append("")
    return "\n".join(lines)
