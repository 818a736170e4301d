"""The bridge's typed configuration, loaded from TOML (defaults in bridge/defaults.toml)."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError
from bridge.keys import check_vehicle_id

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


@dataclass(frozen=True)
class BridgeSection:
    vehicle: str = "ego"
    stale_limit_s: float = 0.5  # s
    wait_for_vision_s: float = 10.0  # s
    publish_control: bool = True


@dataclass(frozen=True)
class ZenohSection:
    lease_ms: int = 1000  # ms


@dataclass(frozen=True)
class RunSection:
    startup_timeout_s: float = 180.0  # s
    shutdown_grace_s: float = 5.0  # s


@dataclass(frozen=True)
class BridgeConfig:
    bridge: BridgeSection = BridgeSection()
    zenoh: ZenohSection = ZenohSection()
    run: RunSection = RunSection()


def _apply(cfg: BridgeConfig, data: dict[str, Any], where: str) -> BridgeConfig:
    groups: dict[str, Any] = {}
    for section, values in data.items():
        if section not in {f.name for f in fields(BridgeConfig)}:
            raise BridgeError(f"{where}: unknown section [{section}]")
        if not isinstance(values, dict):
            raise BridgeError(f"{where}: {section} must be a table")
        group = getattr(cfg, section)
        changes: dict[str, Any] = {}
        for key, value in values.items():
            names = {f.name: f for f in fields(group)}
            if key not in names:
                raise BridgeError(f"{where}: unknown key {section}.{key} (known: {', '.join(sorted(names))})")
            current = getattr(group, key)
            ok = (
                isinstance(value, bool)
                if isinstance(current, bool)
                else isinstance(value, int | float) and not isinstance(value, bool)
                if isinstance(current, float)
                else isinstance(value, int) and not isinstance(value, bool)
                if isinstance(current, int)
                else isinstance(value, type(current))
            )
            if not ok:
                raise BridgeError(f"{where}: {section}.{key} has the wrong type ({value!r})")
            changes[key] = float(value) if isinstance(current, float) else value
        groups[section] = replace(group, **changes)
    return validate(replace(cfg, **groups))


def validate(cfg: BridgeConfig) -> BridgeConfig:
    check_vehicle_id(cfg.bridge.vehicle)
    if not 0.0 < cfg.bridge.stale_limit_s < 60.0:
        raise BridgeError(f"bridge.stale_limit_s must be in (0, 60) s, got {cfg.bridge.stale_limit_s}")
    if cfg.bridge.wait_for_vision_s < 0:
        raise BridgeError("bridge.wait_for_vision_s must be >= 0")
    if cfg.zenoh.lease_ms <= 0:
        raise BridgeError("zenoh.lease_ms must be positive")
    if cfg.run.startup_timeout_s <= 0 or cfg.run.shutdown_grace_s <= 0:
        raise BridgeError("run.startup_timeout_s and run.shutdown_grace_s must be positive")
    return cfg


def load_bridge_config(path: str | Path | None = None) -> BridgeConfig:
    """Defaults from bridge/defaults.toml, then the file at ``path`` (if given)."""
    cfg = BridgeConfig()
    for p, where in ((DEFAULTS_PATH, "bridge/defaults.toml"), (path, str(path))):
        if p is None:
            continue
        try:
            data = tomllib.loads(Path(p).read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise BridgeError(f"bridge config not found: {p}") from None
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise BridgeError(f"cannot read bridge config {p}: {exc}") from None
        cfg = _apply(cfg, data, where)
    return cfg
