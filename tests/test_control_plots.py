"""The comparison plots: lead over the whole run, legends off the curves, gap = 0 apart, eta lines visible."""

from __future__ import annotations

import re
from pathlib import Path

import matplotlib.colors as mcolors
import numpy as np
import pytest

from control.config import load_config
from control.controllers import CONTROLLERS
from control.plots import MIN_SPAN, TIME_LABEL, eta_groups, figure, min_span_limits
from control.scenarios import build_scenarios
from control.simulate import Trace, run

CFG = load_config(None)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def traces_r2() -> list[Trace]:
    (scenario,) = build_scenarios("eq62", CFG, [2.0], None)
    return [run(scenario, name, CFG) for name in CONTROLLERS]


def test_eta_lines_of_equal_authority_are_one_line(traces_r2: list[Trace]) -> None:
    names = [tr.controller for tr in traces_r2]
    assert names[0] == "driver" and traces_r2[0].collision  # the driver alone collides at R = 2 s
    groups = [[names[i] for i in g] for g in eta_groups(traces_r2)]
    assert groups == [["driver"], [n for n in names if n != "driver"]]


def test_figure_layout(traces_r2: list[Trace]) -> None:
    import matplotlib.pyplot as plt

    fig = figure(traces_r2, "eq62, R = 2 s")
    try:
        ax_v, ax_s, _ax_a, _ax_e, ax_eta, _ax_g = fig.axes
        lead = next(line for line in ax_v.get_lines() if line.get_label() == "lead")
        assert float(np.max(lead.get_xdata())) == pytest.approx(100.0)  # not cut at the driver's 27.4 s crash
        controller_colours = {mcolors.to_hex(line.get_color()) for line in ax_v.get_lines()[1:]}
        zero = next(line for line in ax_s.get_lines() if line.get_label() == "gap = 0 (collision)")
        assert mcolors.to_hex(zero.get_color()) not in controller_colours
        assert len(ax_eta.get_lines()) == 2  # driver, and one line for the four blended controllers
        desired = next(line for line in ax_s.get_lines() if str(line.get_label()).startswith("s0 + T v"))
        assert desired.get_label() == "s0 + T v (hinf)"  # a full-length blended run, not the crashed driver
        # the controllers' legend sits above the panels, so no panel legend lists the controllers
        (fig_legend,) = fig.legends
        assert [t.get_text() for t in fig_legend.get_texts()][0] == "driver (collides at 27.4 s)"
        top = min(ax.get_position().y1 for ax in fig.axes[:2])
        fig.canvas.draw()
        legend_box = fig_legend.get_window_extent().transformed(fig.transFigure.inverted())
        assert legend_box.y0 >= top
    finally:
        plt.close(fig)


@pytest.mark.parametrize(
    ("lo", "hi", "span", "expected"),
    [
        (19.98, 20.02, 2.0, (19.0, 21.0)),  # a constant speed: 2 m/s around it, not +-0.02 of noise
        (0.0, 40.0, 5.0, (0.0, 40.0)),  # enough span: unchanged
        (0.1, 0.3, 5.0, (0.0, 5.0)),  # non-negative data never get a negative axis
        (-0.3, -0.1, 1.0, (-0.7, 0.3)),  # a negative quantity may (centred)
    ],
)
def test_min_span_limits(lo: float, hi: float, span: float, expected: tuple[float, float]) -> None:
    assert min_span_limits(lo, hi, span) == pytest.approx(expected)


def _labels(fig: object) -> list[str]:
    return [lab for ax in fig.axes for lab in (ax.get_xlabel(), ax.get_ylabel()) if lab]  # type: ignore[attr-defined]


def test_one_axis_label_style_and_minimum_spans(traces_r2: list[Trace]) -> None:
    """Units in square brackets, time as t [s], in the comparison figure, the scenario timeline and the eval
    plot; nearly constant series drawn on a minimum span."""
    import matplotlib.pyplot as plt

    from control.suite.catalogue import by_name
    from control.suite.plot import figure as timeline_figure
    from control.suite.runner import evaluate

    res = evaluate(by_name(["glance_3_5s"])[0], CFG, "a-ftsmc")  # speed within +-0.02 m/s of 20 m/s
    figs = [figure(traces_r2, "eq62, R = 2 s"), timeline_figure(res)]
    try:
        for fig in figs:
            labels = _labels(fig)
            assert TIME_LABEL in labels
            assert not [lab for lab in labels if re.search(r"\((s|m|m/s|m/s\^2)\)|/ 3|time \(", lab)], labels
        ax_v = next(ax for ax in figs[1].axes if ax.get_ylabel() == "speed [m/s]")
        lo, hi = ax_v.get_ylim()
        assert np.ptp(res.timeline.speed_mps) < 0.05 and hi - lo >= MIN_SPAN["speed"]
    finally:
        for fig in figs:
            plt.close(fig)
    src = (ROOT / "dms" / "eval" / "plots.py").read_text()  # the eval plot's time axis, by its source
    assert 'set_xlabel(f"t [s]' in src and "time (s)" not in src


def test_scenario_timeline_names_levels_styles_and_mode_shading() -> None:
    """The driver-state floor and R are told apart by colour and style; the warning level is drawn on named
    levels; the mode shading has a legend entry per mode (in its colour)."""
    import matplotlib.pyplot as plt

    from control.suite.catalogue import by_name
    from control.suite.plot import MODE_COLOURS
    from control.suite.plot import figure as timeline_figure
    from control.suite.runner import evaluate
    from control.types import MODES, WARNING_LEVELS

    res = evaluate(by_name(["unresponsive"])[0], CFG, "a-ftsmc")
    fig = timeline_figure(res)
    try:
        ax_w = next(ax for ax in fig.axes if ax.get_ylabel() == "warning")
        assert [t.get_text() for t in ax_w.get_yticklabels()] == list(WARNING_LEVELS)
        (warning,) = ax_w.get_lines()[:1]
        assert set(np.unique(warning.get_ydata())) <= set(range(len(WARNING_LEVELS)))  # levels, not level / 3
        assert max(warning.get_ydata()) == WARNING_LEVELS.index("critical")  # this driver reaches critical
        ax_e = next(ax for ax in fig.axes if ax.get_ylabel() == "eta")
        ax_r = next(ax for ax in fig.axes if ax.get_ylabel() == "R [s]")
        lines = {str(ln.get_label()): ln for ax in (ax_e, ax_r) for ln in ax.get_lines()}
        styles = {(mcolors.to_hex(ln.get_color()), ln.get_linestyle()) for ln in lines.values()}
        assert len(styles) == len(lines) == 3  # eta, the floor, R: three colour + style pairs
        colours = [mcolors.to_hex(ln.get_color()) for ln in lines.values()]
        assert len(set(colours)) == 3  # and three colours
        assert ax_r.get_ylim()[0] == 0.0  # R from 0: a constant R is a flat line, not a zoomed one
        ax_m = next(ax for ax in fig.axes if ax.get_ylabel() == "mode")
        legend = ax_m.get_legend()
        entries = {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles, strict=True)}
        for mode in MODES:
            patch = entries[f"mode: {mode}"]
            assert mcolors.to_hex(patch.get_facecolor()) == mcolors.to_hex(MODE_COLOURS[mode])
    finally:
        plt.close(fig)
