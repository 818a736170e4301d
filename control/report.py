"""Comparison table (like the paper's Table of Section IV) and JSON output of run metrics."""

from __future__ import annotations

import json
import textwrap
from collections.abc import Sequence

from control.metrics import RunMetrics
from control.sweep import Boundary

HEADER = (
    "scenario",
    "R [s]",
    "controller",
    "collision",
    "min gap",
    "max|e1|",
    "e1set",
    "max|a-aL|",
    "ex3s",
    "osc",
    "ts_e1",
    "ts_acc",
    "jerkRMS",
    "xi_hat",
)

_LEGEND_TEXT = (
    "collision: time of gap <= 0 (the run stops) or 'no'. min gap, max|e1|, e1set (max |e1| from 5 s "
    "after each lead manoeuvre to the next one) in m. max|a-aL| and ex3s (the same excluding 3 s after "
    "each lead acceleration step) in m/s^2. osc: largest number of acceleration reversals (|a| > 0.2) "
    "in a post-manoeuvre window. ts_e1, ts_acc: mean stabilisation time over the manoeuvres "
    "(|e1| <= 0.5 m, |a-aL| <= 0.1 m/s^2; a never-settled window counts as its length), s. "
    "jerkRMS in m/s^3. xi_hat: final A-FTSMC adaptive gains."
)
LEGEND = "\n".join(textwrap.wrap(_LEGEND_TEXT, width=110))


def _f(x: float | None, nd: int = 2) -> str:
    return "-" if x is None else f"{x:.{nd}f}"


def row(m: RunMetrics) -> tuple[str, ...]:
    gains = "-" if m.final_adaptive_gains is None else "/".join(f"{g:.3g}" for g in m.final_adaptive_gains)
    r = m.label if m.reaction_time_s is None else f"{m.reaction_time_s:g}"
    return (
        m.scenario,
        r,
        m.controller,
        "no" if not m.collision else f"{m.collision_time_s:.2f} s",
        _f(m.min_gap_m),
        _f(m.max_abs_e1_m, 3),
        _f(m.settled_abs_e1_m, 3),
        _f(m.max_abs_accel_error_mps2),
        _f(m.accel_error_excl_3s_mps2, 3),
        str(m.oscillations),
        _f(m.mean_ts_e1_s),
        _f(m.mean_ts_accel_s),
        _f(m.rms_jerk_mps3, 3),
        gains,
    )


def _grid(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(x.rstrip() for x in out)


def table(metrics: Sequence[RunMetrics]) -> str:
    return _grid(HEADER, [row(m) for m in metrics])


def to_json(metrics: Sequence[RunMetrics]) -> str:
    return json.dumps([m.to_json() for m in metrics], indent=2)


def boundary_rows(bounds: Sequence[Boundary], labels: Sequence[str]) -> list[dict[str, object]]:
    return [
        {
            "controller": b.controller,
            "config": labels[b.config_index],
            "r_star_s": b.r_star_s,
            "safe_s": b.safe_s,
            "collide_s": b.collide_s,
            "searched_up_to_s": b.r_hi_s,
            "runs": b.runs,
        }
        for b in bounds
    ]


def boundary_table(bounds: Sequence[Boundary], labels: Sequence[str]) -> str:
    rows = []
    for b in bounds:
        if b.r_star_s is None:
            star, bracket = f"none <= {b.r_hi_s:g}", "-"
        else:
            star = f"{b.r_star_s:.4f}"
            bracket = f"({'-' if b.safe_s is None else f'{b.safe_s:.4f}'}, {b.collide_s:.4f}]"
        rows.append((b.controller, labels[b.config_index], star, bracket, str(b.runs)))
    return _grid(("controller", "config", "R* [s]", "bracket (safe, collides]", "runs"), rows)
