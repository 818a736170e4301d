"""Intelligent Driver Model (paper eq 3-6) as pure float functions."""

from __future__ import annotations

import math

from control.params import IdmParams


def idm_desired_gap(v_mps: float, v_lead_mps: float, p: IdmParams) -> float:
    """IDM dynamic desired gap s* = max(s0 + v T + v (v - vL) / (2 sqrt(a b)), s0), m."""
    dyn = (
        p.s0_m
        + v_mps * p.time_gap_s
        + v_mps * (v_mps - v_lead_mps) / (2.0 * math.sqrt(p.a_max_mps2 * p.b_comfort_mps2))
    )
    return max(dyn, p.s0_m)


def idm_accel(v_mps: float, v_lead_mps: float, gap_m: float, p: IdmParams) -> float:
    """IDM acceleration a_max (1 - (v/v_max)^4 - (s*/max(s, s_min))^2), m/s^2 (unclipped)."""
    s_star = idm_desired_gap(v_mps, v_lead_mps, p)
    ratio = s_star / max(gap_m, p.s_min_m)
    return p.a_max_mps2 * (1.0 - (v_mps / p.v_max_mps) ** 4 - ratio * ratio)


def idm_equilibrium_gap(v_mps: float, p: IdmParams) -> float:
    """Gap at which the IDM gives zero acceleration when following at equal speed v, m."""
    free = 1.0 - (v_mps / p.v_max_mps) ** 4
    if free <= 0.0:
        return math.inf
    return (p.s0_m + v_mps * p.time_gap_s) / math.sqrt(free)


def reference_gap(v_mps: float, p: IdmParams) -> float:
    """Constant-time-gap reference s* = s0 + T v used by the error model (D2), m."""
    return p.s0_m + p.time_gap_s * v_mps
