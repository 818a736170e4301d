"""PNG plots of runs (matplotlib, Agg backend; imported only when plots are requested)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from control.simulate import Trace
from infra.atomic import atomic_target


def plot_runs(traces: Sequence[Trace], path: str | Path, title: str) -> None:
    """Six panels (speed, gap, acceleration, errors, eta, adaptive gains) with one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(13, 10), sharex=True)
    ax_v, ax_s, ax_a, ax_e, ax_eta, ax_g = axes.ravel()
    first = traces[0]
    ax_v.plot(first["t_s"], first["v_lead_mps"], "k--", lw=1.2, label="lead")
    ax_a.plot(first["t_s"], first["a_lead_mps2"], "k--", lw=1.0, label="lead")
    for tr in traces:
        t = tr["t_s"]
        lab = tr.controller + (f" (collides {tr.collision_time_s:.1f} s)" if tr.collision else "")
        ax_v.plot(t, tr["v_mps"], lw=1.0, label=lab)
        ax_s.plot(t, tr["gap_m"], lw=1.0, label=tr.controller)
        ax_a.plot(t, tr["a_mps2"], lw=1.0, label=tr.controller)
        ax_e.plot(t, tr["e1_m"], lw=1.0, label=f"{tr.controller} e1")
        ax_eta.plot(t, tr["eta"], lw=1.0, label=tr.controller)
        for i in range(tr.gains.shape[1]):
            ax_g.plot(t, tr.gains[:, i], lw=1.0, label=f"{tr.controller} xi{i}")
    last = traces[-1]
    ax_s.plot(last["t_s"], last["desired_gap_m"], "k:", lw=1.0, label=f"s0 + T v ({last.controller})")
    ax_s.axhline(0.0, color="r", lw=0.8)
    for ax, name in (
        (ax_v, "speed [m/s]"),
        (ax_s, "gap [m]"),
        (ax_a, "acceleration [m/s^2]"),
        (ax_e, "distance error e1 [m]"),
        (ax_eta, "authority eta"),
        (ax_g, "adaptive gains xi_hat"),
    ):
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
    ax_eta.set_xlabel("t [s]")
    ax_g.set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    try:
        with atomic_target(path) as tmp:
            fig.savefig(tmp, dpi=90, format="png")
    finally:
        plt.close(fig)
