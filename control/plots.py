"""PNG plots of runs (matplotlib, Agg backend; imported only when plots are requested).

Conventions shared by every plot of the package (and control/suite/plot.py): the time axis is ``t [s]``, a value
axis ``name [unit]``; an axis whose data hardly change is widened to a minimum span in its unit
(:func:`min_span_limits`: a constant speed of 20 m/s is drawn as 19-21 m/s, not as +-0.02 m/s of noise)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from control.infra.atomic import atomic_target
from control.simulate import Trace

if TYPE_CHECKING:
    from matplotlib.figure import Figure


GAIN_STYLES = ("-", "--", ":", "-.")
TIME_LABEL = "t [s]"
# the least span each value axis shows, in its unit (speed m/s, gap m, acceleration m/s^2, error m, gains)
MIN_SPAN = {"speed": 2.0, "gap": 5.0, "accel": 1.0, "e1": 1.0, "gains": 0.2}


def min_span_limits(lo: float, hi: float, span: float) -> tuple[float, float]:
    """Axis limits for data in [lo, hi]: unchanged when they span at least ``span``, else ``span`` wide around
    the data's centre (never below 0 when the data are not: a speed or gap does not look negative)."""
    if not (np.isfinite(lo) and np.isfinite(hi)) or hi - lo >= span:
        return lo, hi
    centre = 0.5 * (lo + hi)
    a, b = centre - 0.5 * span, centre + 0.5 * span
    if lo >= 0.0 > a:
        a, b = 0.0, span
    return a, b


def apply_min_span(ax: object, span: float) -> None:
    """Widen ``ax``'s y limits to :func:`min_span_limits` (after everything is drawn)."""
    lo, hi = ax.get_ylim()  # type: ignore[attr-defined]
    ax.set_ylim(*min_span_limits(lo, hi, span))  # type: ignore[attr-defined]


def eta_groups(traces: Sequence[Trace]) -> list[list[int]]:
    """Indices of the traces grouped by identical eta over the steps they share (the blended controllers
    all get the same eta(R), so their lines would lie exactly on top of each other)."""
    groups: list[list[int]] = []
    for i, tr in enumerate(traces):
        for g in groups:
            ref = traces[g[0]]["eta"]
            n = min(ref.shape[0], tr["eta"].shape[0])
            if np.array_equal(ref[:n], tr["eta"][:n]):
                g.append(i)
                break
        else:
            groups.append([i])
    return groups


def figure(traces: Sequence[Trace], title: str) -> Figure:
    """Six panels (speed, gap, acceleration, errors, eta, adaptive gains), one colour per controller in every
    panel, the controllers' legend once above the panels (so it covers no curve), the lead over the whole
    run (from the last full-length trace: a run that collides stops early), gap = 0 in black, one eta line per group
    of controllers with the same eta."""
    import matplotlib  # lazy: heavy, optional (and the Agg backend must be chosen before pyplot loads)

    matplotlib.use("Agg")
    # lazy: heavy, optional
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, axes = plt.subplots(3, 2, figsize=(13, 10.5), sharex=True)
    ax_v, ax_s, ax_a, ax_e, ax_eta, ax_g = axes.ravel()
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = {tr.controller: cycle[i % len(cycle)] for i, tr in enumerate(traces)}
    longest = max(reversed(traces), key=lambda tr: tr.n)  # the last of the full-length runs (a blended one)
    t_all = longest["sim_time_s"]
    ax_v.plot(t_all, longest["lead_speed_mps"], "k--", lw=1.2, label="lead")
    ax_a.plot(t_all, longest["a_lead_mps2"], "k--", lw=1.0, label="lead")
    for tr in traces:
        t, c = tr["sim_time_s"], colour[tr.controller]
        ax_v.plot(t, tr["speed_mps"], lw=1.0, color=c)
        ax_s.plot(t, tr["gap_m"], lw=1.0, color=c)
        ax_a.plot(t, tr["a_mps2"], lw=1.0, color=c)
        ax_e.plot(t, tr["e1_m"], lw=1.0, color=c)
        if tr.collision and tr.collision_time_s is not None:
            for ax in (ax_v, ax_s, ax_a, ax_e):
                ax.axvline(tr.collision_time_s, color=c, lw=0.8, ls=":")
        for i in range(tr.gains.shape[1]):
            ax_g.plot(t, tr.gains[:, i], lw=1.0, color=c, ls=GAIN_STYLES[i % len(GAIN_STYLES)],
                      label=f"{tr.controller} xi{i}")
    for group in eta_groups(traces):
        first = traces[group[0]]
        label = " = ".join(traces[i].controller for i in group)
        ax_eta.plot(first["sim_time_s"], first["eta"], lw=1.2, color=colour[first.controller], label=label)
    ax_s.plot(longest["sim_time_s"], longest["desired_gap_m"], "k:", lw=1.0, label=f"s0 + T v ({longest.controller})")
    ax_s.axhline(0.0, color="k", lw=0.8, ls="--", label="gap = 0 (collision)")
    for ax, name in (
        (ax_v, "speed [m/s]"),
        (ax_s, "gap [m]"),
        (ax_a, "acceleration [m/s^2]"),
        (ax_e, "distance error e1 [m]"),
        (ax_eta, "machine authority eta"),
        (ax_g, "adaptive gains xi_hat"),
    ):
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best", framealpha=0.6)
    ax_eta.set_ylim(-0.05, 1.05)
    for ax, key in ((ax_v, "speed"), (ax_s, "gap"), (ax_a, "accel"), (ax_e, "e1"), (ax_g, "gains")):
        apply_min_span(ax, MIN_SPAN[key])
    ax_eta.set_xlabel(TIME_LABEL)
    ax_g.set_xlabel(TIME_LABEL)
    handles = [
        Line2D([], [], color=colour[tr.controller], lw=1.5,
               label=tr.controller + (f" (collides at {tr.collision_time_s:.1f} s)" if tr.collision else ""))
        for tr in traces
    ]
    fig.legend(handles=handles, loc="upper center", ncol=len(handles), fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.965))
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.95))
    return fig


def plot_runs(traces: Sequence[Trace], path: str | Path, title: str) -> None:
    """:func:`figure` of ``traces`` written (atomically) as a PNG to ``path``."""
    # lazy: loads matplotlib (heavy, optional)
    import matplotlib.pyplot as plt

    fig = figure(traces, title)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
    finally:
        plt.close(fig)
