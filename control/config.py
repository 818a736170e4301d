"""Load a :class:`ControlConfig`: the dataclass defaults (control/params.py), a TOML file, ``--set`` overrides.

The mechanism is :mod:`control.infra.tomlconfig` (unknown tables and keys rejected, types and ranges checked, one-line
:class:`ControlError` for any problem); this module adds the cross-field checks of :func:`control.params.validate`.
``hmvfas simulate --print-config`` prints :func:`config_to_toml` of the defaults: every setting with its unit and
range, as TOML that ``--config`` accepts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from control.errors import ControlError
from control.infra import tomlconfig
from control.params import ControlConfig, validate

HEADER = (
    "HM-VFAS control configuration (hmvfas simulate / sweep / control --config PATH.toml; --set section.key=value).\n"
    "SI units, named in each comment as [unit]; ranges as [lo, hi]. Unknown keys are rejected."
)


def load_config(
    path: str | Path | None = None, overrides: Sequence[str] | Mapping[str, Any] | None = None
) -> ControlConfig:
    """Defaults, then the TOML file at ``path`` (if given), then ``overrides`` (``"section.key=value"`` strings
    or a ``{section: {key: value}}`` mapping); validated."""
    return validate(tomlconfig.load(ControlConfig(), ControlError, path, overrides))


def apply_overrides(cfg: ControlConfig, data: Mapping[str, Any]) -> ControlConfig:
    """``cfg`` with the ``{section: {key: value}}`` overrides applied and validated (the sweep's ``--grid``)."""
    return validate(tomlconfig.check(tomlconfig.apply(cfg, data, ControlError, where="--grid"), ControlError))


def config_to_toml(cfg: ControlConfig) -> str:
    """Every setting of ``cfg`` as commented TOML (``--print-config``); loads back to ``cfg``."""
    return tomlconfig.to_toml(cfg, HEADER)
