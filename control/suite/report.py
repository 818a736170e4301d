"""Table and JSON of scenario-suite results."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

from control.suite.runner import ScenarioResult, to_dict

HEADER = ("scenario", "result", "checks", "first warnings [s]", "mode changes [s]", "min gap", "MRM decel", "end")
LEGEND = (
    "first warnings: time the level first reached pre_alert (p), alert (a), critical (c). mode changes: each\n"
    "change of the controller's mode. min gap in m; MRM decel: largest deceleration in mrm/held_stop, m/s^2;\n"
    "end: mode and speed at the end."
)


def _t(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def row(res: ScenarioResult) -> tuple[str, ...]:
    f = res.first_s
    warnings = f"p {_t(f['pre_alert'])} a {_t(f['alert'])} c {_t(f['critical'])}"
    modes = ", ".join(f"{t.to_mode} {t.t_s:.2f}" for t in res.transitions) or "-"
    d = to_dict(res)
    decel = float(d["mrm_max_decel_mps2"])  # type: ignore[arg-type]
    return (
        res.scenario.name,
        "PASS" if res.passed else "FAIL",
        f"{sum(c.passed for c in res.checks)}/{len(res.checks)}",
        warnings,
        modes,
        f"{float(d['min_gap_m']):.2f}",  # type: ignore[arg-type]
        "-" if decel == 0.0 else f"{decel:.2f}",
        f"{d['end_mode']} {float(d['end_speed_mps']):.1f} m/s",  # type: ignore[arg-type]
    )


def table(results: Sequence[ScenarioResult]) -> str:
    """Aligned text table, the failed checks under it, and the legend."""
    rows = [HEADER, *(row(r) for r in results)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(HEADER))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    failed = [(r.scenario.name, c) for r in results for c in r.checks if not c.passed]
    n_pass = sum(r.passed for r in results)
    lines.append("")
    lines.append(f"{n_pass}/{len(results)} scenarios passed")
    for name, c in failed:
        lines.append(f"  FAILED {name}: {c.name} ({c.detail})")
    lines.append("")
    lines.append(LEGEND)
    return "\n".join(lines)


def to_json(results: Sequence[ScenarioResult], controller: str, provenance: dict[str, Any] | None = None) -> str:
    """The suite's results as JSON (``--json``; ``summary.json`` adds the ``provenance`` block)."""
    data: dict[str, Any] = {
        "controller": controller,
        "passed": sum(r.passed for r in results),
        "failed": sum(not r.passed for r in results),
        "scenarios": [to_dict(r) for r in results],
    }
    if provenance is not None:
        data["provenance"] = provenance
    return json.dumps(data, indent=2)
