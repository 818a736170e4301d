"""Zenoh key expressions: the one module that spells them.

Layout (``<vehicle>`` is a validated id such as ``ego``)::

    hmvfas/<vehicle>/driver/state     driver-state estimates (vision -> controller), also a queryable (latest)
    hmvfas/<vehicle>/driver/alive     liveliness token of the vision process
    hmvfas/<vehicle>/control/state    one controller step (controller -> anyone)
"""

from __future__ import annotations

import re

from bridge.errors import BridgeError

ROOT = "hmvfas"
_VEHICLE_RE = re.compile(r"[A-Za-z0-9_\-]{1,64}")


def check_vehicle_id(vehicle: str) -> str:
    """Return ``vehicle`` if it is a usable key segment (1-64 of ``A-Za-z0-9_-``), else raise BridgeError."""
    if not isinstance(vehicle, str) or not _VEHICLE_RE.fullmatch(vehicle):
        raise BridgeError(f"invalid vehicle id {vehicle!r}: use 1-64 letters, digits, '_' or '-'")
    return vehicle


def driver_state(vehicle: str) -> str:
    """Key of the driver-state publications (and of the vision queryable)."""
    return f"{ROOT}/{check_vehicle_id(vehicle)}/driver/state"


def driver_alive(vehicle: str) -> str:
    """Key of the vision process's liveliness token."""
    return f"{ROOT}/{check_vehicle_id(vehicle)}/driver/alive"


def control_state(vehicle: str) -> str:
    """Key of the controller-state publications."""
    return f"{ROOT}/{check_vehicle_id(vehicle)}/control/state"
