"""The bridge's typed configuration (``--bridge-config PATH.toml``), through :mod:`control.infra.tomlconfig`.

The defaults live here, once, with their units and ranges; ``python -m bridge.settings [PATH.toml]`` prints the
effective settings as commented TOML.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bridge.errors import BridgeError
from bridge.keys import check_vehicle_id
from control.infra.tomlconfig import load, section, setting, to_toml

HEADER = (
    "HM-VFAS bridge settings (hmvfas control / vision / run / router --bridge-config PATH.toml).\n"
    "Units in each comment as [unit]; ranges as [lo, hi]. Unknown keys are rejected."
)


@dataclass(frozen=True)
class BridgeSection:
    """The two processes."""

    vehicle: str = setting("ego", "vehicle id, the <vehicle> segment of every key expression hmvfas/<vehicle>/...")
    stale_limit_s: float = setting(
        0.5,
        "fail-safe (eta = 1) when the newest valid R is older than this",
        "s",
        lo=0,
        hi=60,
        lo_open=True,
        hi_open=True,
    )
    wait_for_vision_s: float = setting(
        10.0, "hmvfas control: wait for a first valid estimate before starting", "s", lo=0
    )
    clock_window_s: float = setting(
        10.0,
        "hmvfas control: a driver_state whose wall_time_s or publish_time_s is further than this from the "
        "controller's clock is rejected (clock_window)",
        "s",
        lo=0,
        lo_open=True,
    )
    publish_control: bool = setting(True, "publish every controller step on hmvfas/<vehicle>/control/state")
    driver_state_schema: int = setting(
        2,
        "hmvfas vision: driver_state schema to publish (2: R, flags, driver states; 1: R only, for an old controller)",
        lo=1,
        hi=2,
    )


@dataclass(frozen=True)
class ZenohSection:
    """Zenoh sessions."""

    lease_ms: int = setting(1000, "link lease: a hung peer is declared gone after this long (Zenoh: 10000)", "ms", lo=1)


@dataclass(frozen=True)
class RunSection:
    """hmvfas run."""

    startup_timeout_s: float = setting(
        180.0, "longest wait for the vision process's first estimate (model load)", "s", lo=0.0, lo_open=True
    )
    shutdown_grace_s: float = setting(
        5.0,
        "a stopping child gets this long after SIGINT (or SIGTERM) before SIGTERM, then before SIGKILL",
        "s",
        lo=0,
        lo_open=True,
    )
    vision_hang_limit_s: float = setting(
        2.0,
        "the vision process counts as hung (killed, restarted) after publishing no estimate for this long",
        "s",
        lo=0,
        hi=3600,
        lo_open=True,
    )
    vision_restart_backoff_s: float = setting(
        1.0,
        "wait before the second restart within 60 s (the first is immediate); doubled for each further one",
        "s",
        lo=0,
    )
    vision_restart_backoff_max_s: float = setting(30.0, "longest wait before a vision restart", "s", lo=0)
    vision_standby: bool = setting(
        True,
        "keep a second vision process ready (models loaded, waiting) that takes over at once when the running "
        "one dies or hangs",
    )
    vision_restarts_per_minute: int = setting(
        5, "restarts allowed within any 60 s; one more failure ends the run (exit 1); 0 = never restart", lo=0
    )


@dataclass(frozen=True)
class BridgeConfig:
    bridge: BridgeSection = section(BridgeSection)
    zenoh: ZenohSection = section(ZenohSection)
    run: RunSection = section(RunSection)


def validate(cfg: BridgeConfig) -> BridgeConfig:
    """The checks beyond the ranges: a vehicle id usable in key expressions."""
    check_vehicle_id(cfg.bridge.vehicle)
    return cfg


def load_bridge_config(
    path: str | Path | None = None, overrides: Sequence[str] | Mapping[str, Any] | None = None
) -> BridgeConfig:
    """The defaults, then the TOML file at ``path`` (if given), then ``overrides``; a one-line BridgeError."""
    return validate(load(BridgeConfig(), BridgeError, path, overrides))


def config_to_toml(cfg: BridgeConfig) -> str:
    return to_toml(cfg, HEADER)


if __name__ == "__main__":
    try:
        print(config_to_toml(load_bridge_config(sys.argv[1] if len(sys.argv) > 1 else None)), end="")
    except BridgeError as exc:
        sys.exit(f"python -m bridge.settings: error: {exc}")
