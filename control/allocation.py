"""Authority allocation eta_c(R) (paper eq 11, D14) and the Km normalisation (D6)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from control.params import AllocationParams


def authority(r_s: float, p: AllocationParams) -> float:
    """eta_c(R): 0 below Rmin, k1 (1 + tanh(k2 (R - Rmid))) on [Rmin, Rmax], 1 above Rmax (1 = machine)."""
    if r_s < p.r_min_s:
        return 0.0
    if r_s > p.r_max_s:
        return 1.0
    return p.k1 * (1.0 + math.tanh(p.k2 * (r_s - p.r_mid_s)))


def authority_array(r_s: NDArray[np.float64], p: AllocationParams) -> NDArray[np.float64]:
    """Vectorised :func:`authority` (same branches, elementwise)."""
    r = np.asarray(r_s, dtype=np.float64)
    mid = p.k1 * (1.0 + np.tanh(p.k2 * (r - p.r_mid_s)))
    out: NDArray[np.float64] = np.where(r < p.r_min_s, 0.0, np.where(r > p.r_max_s, 1.0, mid))
    return out


def km_of(eta: float, p: AllocationParams) -> float:
    """Known lower bound of the control gain, Km = kappa max(eta, eta_floor)."""
    return p.kappa * max(eta, p.eta_floor)
