"""H-infinity state feedback from the game algebraic Riccati equation (spec 2b), solved with scipy."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from control.errors import ControlError
from control.params import HinfParams

A_MAT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
B1_VEC = np.array([[0.0], [0.0], [1.0]])  # disturbance chiE enters dE2/dt
B2_VEC = np.array([[0.0], [0.0], [1.0]])  # normalised control Km w


def solve_game_riccati(g: float, q: tuple[float, float, float], r: float) -> NDArray[np.float64] | None:
    """P of A'P + PA + Q - P (B2 B2'/r - B1 B1'/g^2) P = 0 when g is feasible, else None.

    Feasible: P finite, symmetric positive definite, and A - B2 B2'P/r + B1 B1'P/g^2 Hurwitz.
    """
    b = np.hstack([B1_VEC, B2_VEC])
    rr = np.diag([-g * g, r])
    try:
        p = scipy.linalg.solve_continuous_are(A_MAT, b, np.diag(q), rr)
    except (np.linalg.LinAlgError, ValueError):
        return None
    if not np.all(np.isfinite(p)):
        return None
    p = 0.5 * (p + p.T)
    if np.min(np.linalg.eigvalsh(p)) <= 0.0:
        return None
    closed = A_MAT - B2_VEC @ B2_VEC.T @ p / r + B1_VEC @ B1_VEC.T @ p / (g * g)
    if np.max(np.linalg.eigvals(closed).real) >= 0.0:
        return None
    out: NDArray[np.float64] = p
    return out


def min_attenuation(p: HinfParams) -> float:
    """Smallest feasible g by geometric bisection on [g_lo, g_hi] (``iterations`` halvings of log g)."""
    lo, hi = p.g_lo, p.g_hi
    if solve_game_riccati(hi, p.q, p.r) is None:
        raise ControlError(f"hinf: no feasible attenuation level up to hinf.g_hi = {hi}")
    if solve_game_riccati(lo, p.q, p.r) is not None:
        return lo
    for _ in range(p.iterations):
        mid = math.sqrt(lo * hi)
        if solve_game_riccati(mid, p.q, p.r) is None:
            lo = mid
        else:
            hi = mid
    return hi


@dataclass(frozen=True)
class HinfDesign:
    g_min: float
    g: float
    gain: tuple[float, float, float]  # K on [int E1, E1, E2]


def design(p: HinfParams) -> HinfDesign:
    g_min = min_attenuation(p)
    g = p.g_factor * g_min
    sol = solve_game_riccati(g, p.q, p.r)
    if sol is None:
        raise ControlError(f"hinf: g = {g} (g_factor x g_min) is not feasible")
    k = (B2_VEC.T @ sol / p.r).ravel()
    return HinfDesign(g_min=g_min, g=g, gain=(float(k[0]), float(k[1]), float(k[2])))
