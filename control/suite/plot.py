"""One PNG timeline per scenario (matplotlib, Agg backend; imported only when plots are written)."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from control.infra.atomic import atomic_target
from control.plots import MIN_SPAN, TIME_LABEL, apply_min_span
from control.suite.driver import LOOKS
from control.suite.runner import ScenarioResult
from control.types import MODES, WARNING_LEVELS

if TYPE_CHECKING:
    from matplotlib.figure import Figure

LOOK_COLOURS = {"road": "#ffffff", "away": "#f4c542", "closed": "#9b59b6", "no_face": "#7f8c8d"}
MODE_COLOURS = {"normal": "#2ecc71", "failsafe": "#e67e22", "mrm": "#e74c3c", "held_stop": "#8e0000"}


def _bands(ax: object, t: np.ndarray, idx: np.ndarray, names: tuple[str, ...], colours: dict[str, str]) -> None:
    """Shade the spans of equal ``idx`` with the colour of ``names[idx]``."""
    edges = np.flatnonzero(np.diff(idx)) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [idx.shape[0] - 1]))
    for a, b in zip(starts, ends, strict=True):
        name = names[int(idx[a])]
        if colours[name] != "#ffffff":
            ax.axvspan(t[a], t[b], color=colours[name], alpha=0.25, lw=0)  # type: ignore[attr-defined]


R_COLOUR, FLOOR_COLOUR, ETA_COLOUR = "tab:brown", "tab:purple", "tab:blue"  # R apart from the floor it drives
R_AXIS_MIN_S = 2.5  # the R axis starts at 0 and shows at least this much (a constant R is a flat line)


def figure(res: ScenarioResult) -> Figure:
    """Six panels over time: the driver (what they do, awareness, states), the warning level (named levels),
    authority (eta, the driver-state floor and R, each its own colour and style), mode (shaded, with a legend
    for the shading) and hazard, the motion (speed, lead speed, command u) and the gap; the expected deadlines as
    dotted lines in the panel of their kind.

    Long because: one figure drawn panel by panel on shared axes and colours; the panels are not used apart."""
    # lazy: loads matplotlib (heavy, optional)
    import matplotlib

    matplotlib.use("Agg")
    # lazy: loads matplotlib (heavy, optional)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    tl, sc = res.timeline, res.scenario
    t = tl.t_s
    fig, axes = plt.subplots(
        6, 1, figsize=(12, 13), sharex=True, gridspec_kw={"height_ratios": [1.2, 0.6, 1, 0.9, 1, 0.9]}
    )
    ax_d, ax_w, ax_e, ax_m, ax_v, ax_s = axes
    out = {"fontsize": 7, "loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "framealpha": 0.7}
    _bands(ax_d, t, tl.look, LOOKS, LOOK_COLOURS)
    ax_d.plot(t, tl.awareness, color="k", lw=1.2, label="awareness")
    for i, (name, mask) in enumerate(tl.states.items()):
        if mask.any():
            ax_d.fill_between(
                t,
                -0.12 - 0.06 * i,
                -0.08 - 0.06 * i,
                where=mask,
                step="post",
                label=name,
                color=plt.get_cmap("tab10")(i + 2),
            )
    ax_d.set_ylim(-0.45, 1.08)
    ax_d.set_ylabel("driver")
    handles, _ = ax_d.get_legend_handles_labels()
    handles += [Patch(color=LOOK_COLOURS[k], alpha=0.35, label=f"look: {k}") for k in LOOKS[1:]]
    ax_d.legend(handles=handles, **out)
    ax_w.step(t, tl.warning, where="post", color="tab:red", lw=1.4, label="warning level")
    ax_w.set_yticks(range(len(WARNING_LEVELS)), WARNING_LEVELS)
    ax_w.set_ylim(-0.4, len(WARNING_LEVELS) - 0.6)
    ax_w.set_ylabel("warning")
    ax_e.plot(t, tl.eta, color=ETA_COLOUR, lw=1.3, label="eta (machine authority)")
    ax_e.plot(t, tl.eta_floor, color=FLOOR_COLOUR, lw=1.2, ls="--", label="driver-state floor of eta")
    ax_r = ax_e.twinx()
    ax_r.plot(t, tl.reaction_s, color=R_COLOUR, lw=1.6, alpha=0.8, label="R [s] (gaps: unknown)")
    finite_r = tl.reaction_s[np.isfinite(tl.reaction_s)]
    ax_r.set_ylim(0.0, max(R_AXIS_MIN_S, 1.1 * float(finite_r.max())) if finite_r.size else R_AXIS_MIN_S)
    ax_r.set_ylabel("R [s]")
    ax_e.set_ylim(-0.05, 1.05)
    ax_e.set_ylabel("eta")
    h1, _ = ax_e.get_legend_handles_labels()
    h2, _ = ax_r.get_legend_handles_labels()
    ax_e.legend(handles=h1 + h2, **{**out, "bbox_to_anchor": (1.06, 1.0)})
    _bands(ax_m, t, tl.mode, MODES, MODE_COLOURS)
    ax_m.step(t, tl.mode, where="post", color="k", lw=1.2)
    ax_m.plot(t, np.where(tl.hazard, 3.4, np.nan), color="tab:orange", lw=4, label="hazard")
    ax_m.set_yticks(range(len(MODES)), MODES)
    ax_m.set_ylim(-0.4, 3.7)
    ax_m.set_ylabel("mode")
    shading = [Patch(color=MODE_COLOURS[m], alpha=0.25, label=f"mode: {m}") for m in MODES]
    ax_m.legend(handles=ax_m.get_legend_handles_labels()[0] + shading, **out)
    ax_v.plot(t, tl.speed_mps, color="tab:blue", lw=1.2, label="speed")
    ax_v.plot(t, tl.lead_speed_mps, "k--", lw=1.0, label="lead speed")
    ax_v.set_ylabel("speed [m/s]")
    ax_u = ax_v.twinx()
    ax_u.plot(t, tl.a_applied_mps2, color="tab:red", lw=0.8, label="command u")
    ax_u.set_ylabel("u [m/s^2]")
    h1, _ = ax_v.get_legend_handles_labels()
    h2, _ = ax_u.get_legend_handles_labels()
    ax_v.legend(handles=h1 + h2, **{**out, "bbox_to_anchor": (1.06, 1.0)})
    ax_s.plot(t, tl.gap_m, color="tab:green", lw=1.2, label="gap")
    ax_s.axhline(0.0, color="k", lw=0.8, ls="--", label="gap = 0 (collision)")
    ax_s.set_ylabel("gap [m]")
    ax_s.set_xlabel(TIME_LABEL)
    ax_s.legend(**out)
    for ax, key in ((ax_v, "speed"), (ax_u, "accel"), (ax_s, "gap")):
        apply_min_span(ax, MIN_SPAN[key])
    for e in sc.expects:
        ax = {"mode": ax_m, "warning": ax_w}.get(e.kind, ax_d)
        ax.axvline(e.by_s, color="tab:red", lw=0.7, ls=":")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    verdict = "PASS" if res.passed else "FAIL"
    title = textwrap.fill(f"{sc.name}: {verdict}. {sc.description} (dotted: the expected deadlines)", 130)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.97))
    return fig


def plot_result(res: ScenarioResult, path: str | Path) -> None:
    """:func:`figure` of ``res`` written (atomically) as a PNG to ``path``."""
    # lazy: loads matplotlib (heavy, optional)
    import matplotlib.pyplot as plt

    fig = figure(res)
    try:
        with atomic_target(path, suffix=".png") as tmp:
            fig.savefig(tmp, dpi=80, format="png")
    finally:
        plt.close(fig)
