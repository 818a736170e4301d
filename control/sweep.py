"""Sweeps over R x controller x parameters (vectorised batches) and the collision boundary R* by k-section
(bisection generalised to ``points`` interior points per round, all evaluated in one batch)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.errors import ControlError
from control.lead import LeadProfile
from control.params import ControlConfig
from control.vector import BatchResult, simulate_batch


@dataclass(frozen=True)
class GridRow:
    controller: str
    config_index: int
    reaction_time_s: float
    collision: bool
    collision_time_s: float | None
    min_gap_m: float
    max_abs_e1_m: float
    rms_jerk_mps3: float


def grid(
    controllers: list[str], r_values: list[float], cfgs: list[ControlConfig], lead: LeadProfile
) -> list[GridRow]:
    """Every (controller, config, R) combination; one vectorised batch per controller."""
    rows: list[GridRow] = []
    for name in controllers:
        r_col = np.tile(np.asarray(r_values, dtype=np.float64), len(cfgs))[:, None]
        run_cfgs = [cfg for cfg in cfgs for _ in r_values]
        res = simulate_batch(name, lead, r_col, run_cfgs)
        for i in range(r_col.shape[0]):
            rows.append(_row(name, i // len(r_values), float(r_col[i, 0]), res, i))
    return rows


def _row(name: str, ci: int, r: float, res: BatchResult, i: int) -> GridRow:
    ct = float(res.collision_time_s[i])
    return GridRow(
        controller=name,
        config_index=ci,
        reaction_time_s=r,
        collision=bool(res.collision[i]),
        collision_time_s=None if np.isnan(ct) else ct,
        min_gap_m=float(res.min_gap_m[i]),
        max_abs_e1_m=float(res.max_abs_e1_m[i]),
        rms_jerk_mps3=float(res.rms_jerk_mps3[i]),
    )


@dataclass(frozen=True)
class Boundary:
    """Collision boundary of one controller: the smallest colliding R lies in (safe_s, collide_s]."""

    controller: str
    config_index: int
    r_star_s: float | None  # midpoint of the final bracket; None: no collision up to r_hi
    safe_s: float | None
    collide_s: float | None
    r_hi_s: float
    runs: int  # simulations run for this controller and config (coarse grid + its refinement rounds)


def boundary(
    controller: str,
    lead: LeadProfile,
    cfgs: list[ControlConfig],
    r_lo: float = 0.0,
    r_hi: float = 3.0,
    coarse: int = 31,
    points: int = 7,
    tol_s: float = 1e-3,
) -> list[Boundary]:
    """R* for ``controller`` under each config: coarse grid, then rounds of ``points`` interior points in the
    bracket below the first collision, until the bracket is narrower than ``tol_s``. Assumes that, within the
    bracket found on the grid, collision is monotone in R (the first colliding point is kept each round)."""
    if not (0.0 <= r_lo < r_hi) or coarse < 2 or points < 1 or not tol_s > 0.0:
        raise ControlError("sweep: need 0 <= r_lo < r_hi, coarse >= 2, points >= 1, tol > 0")
    n_cfg = len(cfgs)
    r_grid = np.linspace(r_lo, r_hi, coarse)
    res = simulate_batch(controller, lead, np.tile(r_grid, n_cfg)[:, None], [c for c in cfgs for _ in r_grid])
    coll = res.collision.reshape(n_cfg, coarse)
    runs = np.full(n_cfg, coarse, dtype=np.int64)  # per config: its coarse grid, then its refinement points
    lo = np.full(n_cfg, np.nan)
    hi = np.full(n_cfg, np.nan)
    for ci in range(n_cfg):
        hits = np.flatnonzero(coll[ci])
        if hits.size:
            first = hits[0]
            hi[ci] = r_grid[first]
            lo[ci] = r_grid[first - 1] if first > 0 else np.nan
    active = [ci for ci in range(n_cfg) if not np.isnan(lo[ci])]
    while active and max(hi[ci] - lo[ci] for ci in active) > tol_s:
        frac = np.arange(1, points + 1) / (points + 1)
        rs = np.concatenate([lo[ci] + frac * (hi[ci] - lo[ci]) for ci in active])
        res = simulate_batch(
            controller, lead, rs[:, None], [cfgs[ci] for ci in active for _ in range(points)]
        )
        runs[active] += points
        c = res.collision.reshape(len(active), points)
        for j, ci in enumerate(active):
            pts = lo[ci] + frac * (hi[ci] - lo[ci])
            hits = np.flatnonzero(c[j])
            if hits.size:
                first = hits[0]
                new_hi = pts[first]
                new_lo = pts[first - 1] if first > 0 else lo[ci]
            else:
                new_lo, new_hi = pts[-1], hi[ci]
            lo[ci], hi[ci] = new_lo, new_hi
    out = []
    for ci in range(n_cfg):
        if np.isnan(hi[ci]):
            out.append(Boundary(controller, ci, None, None, None, r_hi, int(runs[ci])))
        elif np.isnan(lo[ci]):
            out.append(Boundary(controller, ci, float(hi[ci]), None, float(hi[ci]), r_hi, int(runs[ci])))
        else:
            mid = float(0.5 * (lo[ci] + hi[ci]))
            out.append(Boundary(controller, ci, mid, float(lo[ci]), float(hi[ci]), r_hi, int(runs[ci])))
    return out
