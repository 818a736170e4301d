"""Load a :class:`ControlConfig` from TOML (defaults: control/defaults.toml); reject unknown keys."""

from __future__ import annotations

import math
import tomllib
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from control.errors import ControlError
from control.params import SECTIONS, ControlConfig, validate

DEFAULTS_PATH = Path(__file__).with_name("defaults.toml")


def _coerce(key: str, current: Any, value: Any) -> Any:
    """Convert a TOML value to the type of the default ``current``; ControlError naming ``key`` otherwise."""
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ControlError(f"{key} must be true or false, got {value!r}")
        return value
    if isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ControlError(f"{key} must be an integer, got {value!r}")
        return value
    if isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ControlError(f"{key} must be a number, got {value!r}")
        return float(value)
    if isinstance(current, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(current):
            raise ControlError(f"{key} must be a list of {len(current)} numbers, got {value!r}")
        return tuple(
            _coerce(f"{key}[{i}]", float(c), v) for i, (c, v) in enumerate(zip(current, value, strict=True))
        )
    raise ControlError(f"{key}: unsupported type")  # pragma: no cover - all fields are covered above


def apply_overrides(cfg: ControlConfig, data: dict[str, Any]) -> ControlConfig:
    """Return ``cfg`` with the ``{section: {key: value}}`` overrides applied and validated."""
    groups: dict[str, Any] = {}
    for section, values in data.items():
        if section not in SECTIONS:
            raise ControlError(f"unknown config section [{section}] (known: {', '.join(SECTIONS)})")
        if not isinstance(values, dict):
            raise ControlError(f"config entry {section!r} must be a table [{section}]")
        group = groups.get(section, getattr(cfg, section))
        names = {f.name for f in fields(group)}
        changes: dict[str, Any] = {}
        for key, value in values.items():
            if key not in names:
                raise ControlError(f"unknown config key {section}.{key} (known: {', '.join(sorted(names))})")
            changes[key] = _coerce(f"{section}.{key}", getattr(group, key), value)
        groups[section] = replace(group, **changes)
    return validate(replace(cfg, **groups))


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> ControlConfig:
    """Defaults, then the TOML file at ``path`` (if given), then ``overrides``; validated."""
    cfg = ControlConfig()
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise ControlError(f"config file not found: {p}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ControlError(f"cannot read config {p}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ControlError(f"malformed TOML in {p}: {exc}") from None
        cfg = apply_overrides(cfg, data)
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    return validate(cfg)


def parse_assignment(text: str) -> tuple[str, str, Any]:
    """Parse ``section.key=value`` (value in TOML syntax, e.g. ``0.4`` or ``[1, 2, 3]``)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise ControlError(f"expected section.key=value, got {text!r}")
    lhs, rhs = text.split("=", 1)
    section, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        raise ControlError(f"cannot parse value of {lhs.strip()}: {rhs!r}") from None
    if isinstance(value, float) and math.isnan(value):
        raise ControlError(f"{lhs.strip()} = nan is not a finite number")
    return section, key, value
