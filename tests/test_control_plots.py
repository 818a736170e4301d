"""The comparison plots: lead over the whole run, legends off the curves, gap = 0 apart, eta lines visible."""

from __future__ import annotations

import matplotlib.colors as mcolors
import numpy as np
import pytest

from control.config import load_config
from control.controllers import CONTROLLERS
from control.plots import eta_groups, figure
from control.scenarios import build_scenarios
from control.simulate import Trace, run

CFG = load_config(None)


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
