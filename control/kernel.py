"""The equations of one shared-control step (spec section 2), written once for a float and for a numpy array.

:class:`control.engine.Engine` calls them on floats (one run), :func:`control.vector.simulate_batch` on arrays
(one entry per run). Each is pure arithmetic in one fixed operation order, so the two paths give the same bits
for the same inputs, but for IDM's ``v**4`` (numpy's power and Python's differ in the last bit for ~5 % of
inputs). tests/test_control_vector.py checks both, and the whole batch against the engine to 1e-9, the
tolerance that absorbs these and numpy's and ``math``'s ``exp``/``pow`` differences in the sliding-mode law. The
clamps (``max``/``clip``) stay with the callers: ``if`` on floats, ``np.clip`` on arrays, the same values.

``T`` is a float or a float64 array; parameters named ``v_lead``/``a_lead``/``dt`` are one float for all runs.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

T = TypeVar("T", float, NDArray[np.float64])


def idm_desired_gap_m(s0_m: T, time_gap_s: T, bnorm: T, vd: T, vld: T) -> T:
    """IDM's desired gap s* on the delayed state (eq 4), before the floor s0: s0 + v T + v (v - vL) / 2 sqrt(ab)."""
    return s0_m + vd * time_gap_s + vd * (vd - vld) / bnorm


def idm_accel_mps2(a_max_mps2: T, v4_max: T, vd: T, ratio: T) -> T:
    """IDM's acceleration (eq 3) for ``ratio`` = s* / max(s, s_min), before the vehicle's limits."""
    return a_max_mps2 * (1.0 - vd**4 / v4_max - ratio * ratio)


def mirrored_errors(s0_m: T, time_gap_s: T, s: T, v: T, a: T, v_lead: float) -> tuple[T, T, T]:
    """(desired gap s0 + T v, e1m = desired - s, e2m = v + T a - vL): the errors the controllers act on."""
    ref = s0_m + time_gap_s * v
    return ref, ref - s, v + time_gap_s * a - v_lead


def machine_request_mps2(a: T, tau_s: T, time_gap_s: T, w: T) -> T:
    """The machine request h = a + (tau / T) w for the normalised law output w, before the request limit."""
    return a + (tau_s / time_gap_s) * w


def blended_mps2(eta: T, a_driver: T, h: T) -> T:
    """The blended command u = (1 - eta) a_driver + eta h, before the actuator's limits."""
    return (1.0 - eta) * a_driver + eta * h


def disturbance_chi_e(a_lead: float, a: T, time_gap_s: T, tau_s: T, eta: T, a_driver: T) -> T:
    """chi_e of the mirrored error model, m/s^2: -(aL - a - (T / tau)(1 - eta)(a_driver - a))."""
    return -(a_lead - a - (time_gap_s / tau_s) * (1.0 - eta) * (a_driver - a))


def euler_update(s: T, v: T, a: T, u: T, v_lead: float, dt: float, tau_s: T) -> tuple[T, T, T]:
    """(gap, speed, acceleration) after dt (explicit Euler of s' = vL - v, v' = a, a' = (u - a) / tau), before
    the stop clamp (speed never below 0, then no negative acceleration)."""
    return s + dt * (v_lead - v), v + dt * a, a + dt * (u - a) / tau_s
