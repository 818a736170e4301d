"""The control part of an output folder's provenance: the ``provenance`` block of a controller, simulation or
scenario-suite ``summary.json`` (:func:`control.infra.provenance.build_provenance` with the control
configuration and the input files: a lead-profile CSV, a reaction-time trace). No models run on this side."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from control.infra.provenance import Invocation, build_provenance, file_identity
from control.params import ControlConfig


def run_inputs(scenario: str | None, reaction_trace: str | Path | None = None) -> list[dict[str, Any]]:
    """The input files of a control run: a scenario given as a lead-profile CSV (a built-in one, eq62 or sudden,
    is not a file) and a reaction-time trace (``frames.csv`` of a dms run) when replayed."""
    out: list[dict[str, Any]] = []
    if scenario is not None and Path(scenario).suffix.lower() == ".csv":
        out.append({**file_identity(scenario), "role": "lead profile"})
    if reaction_trace is not None:
        out.append({**file_identity(reaction_trace), "role": "reaction-time trace"})
    return out


def control_provenance(
    cfg: ControlConfig,
    invocation: Invocation,
    inputs: Sequence[dict[str, Any]] = (),
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``provenance`` block of a control-side run with configuration ``cfg`` (``extra``: named blocks, e.g.
    the plant)."""
    return build_provenance(
        invocation,
        config=dataclasses.asdict(cfg),
        defaults=dataclasses.asdict(ControlConfig()),
        inputs=inputs,
        extra=extra,
    )
