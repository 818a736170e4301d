"""The top-down view of SUMO traffic around the ego in Rerun (``control/traffic``, the "Traffic" tab beside gap
and speed): every vehicle within ``[sumo] view_radius_m`` of the ego as its outline, on the ``sim_time`` and
``wall_time`` timelines of the controller's steps.

Coordinates are SUMO's network x (east) and y (north) in m, relative to the ego's front bumper, drawn with north
up (the 2D view's y points down, so y is negated). Colours: the ego red, its current leader blue, the rest grey;
each outline is labelled with its SUMO vehicle id. Logged every :data:`EVERY_STEPS` controller steps (10 Hz at
dt = 10 ms) from the controller's thread (Rerun's time is per thread, so the recorder's worker is undisturbed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from bridge.recording import layout
from bridge.recording.control import ControlRecorder
from bridge.schema import ControlStateMsg
from control.sumo.plant import SumoPlant, VehicleView

EVERY_STEPS = 10
EGO_RGB = (230, 60, 50)
LEAD_RGB = (60, 110, 230)
OTHER_RGB = (150, 150, 150)


def outline(v: VehicleView, origin_x_m: float, origin_y_m: float) -> list[tuple[float, float]]:
    """The closed outline (5 points) of ``v`` in view coordinates (x east, y south, m) around the origin.
    SUMO's angle: 0 = north, clockwise; its position is the front bumper's centre."""
    th = math.radians(v.angle_deg)
    dx, dy = math.sin(th), math.cos(th)  # heading, east / north
    nx, ny = dy, -dx  # to the right of the heading
    fx, fy = v.x_m - origin_x_m, v.y_m - origin_y_m
    rx, ry = fx - v.length_m * dx, fy - v.length_m * dy
    hw = v.width_m / 2.0
    pts = [(fx + hw * nx, fy + hw * ny), (fx - hw * nx, fy - hw * ny), (rx - hw * nx, ry - hw * ny),
           (rx + hw * nx, ry + hw * ny)]
    pts.append(pts[0])
    return [(x, -y) for x, y in pts]


def strips(views: Sequence[VehicleView], lead_id: str) -> tuple[list[list[tuple[float, float]]],
                                                               list[tuple[int, int, int]], list[str]]:
    """Outlines, colours and labels of ``views`` (the ego first, as :meth:`SumoPlant.nearby` gives them)."""
    if not views:
        return [], [], []
    ox, oy = views[0].x_m, views[0].y_m
    lines = [outline(v, ox, oy) for v in views]
    colors = [EGO_RGB if i == 0 else LEAD_RGB if v.id == lead_id else OTHER_RGB for i, v in enumerate(views)]
    return lines, colors, [v.id for v in views]


class TrafficLogger:
    """A :class:`bridge.controller_node.StepLogger`: each step to ``recorder``, and every :data:`EVERY_STEPS`
    steps the traffic within ``radius_m`` of the ego as :data:`layout.TRAFFIC` outlines."""

    def __init__(self, recorder: ControlRecorder, plant: SumoPlant, radius_m: float) -> None:
        self._rec = recorder
        self._plant = plant
        self._radius = radius_m
        self._n = 0

    def log_step(self, msg: ControlStateMsg) -> None:
        self._rec.log_step(msg)
        if self._n % EVERY_STEPS == 0 and self._rec.stream is not None:
            # lazy: loads rerun (heavy, optional)
            import rerun as rr

            lines, colors, labels = strips(self._plant.nearby(self._radius), self._plant.lead_id)
            stream = self._rec.stream
            stream.set_time(layout.TL_WALL, timestamp=msg.wall_time_s)
            if math.isfinite(msg.sim_time_s):
                stream.set_time(layout.TL_SIM, duration=msg.sim_time_s)
            stream.log(layout.TRAFFIC, rr.LineStrips2D(lines, colors=colors, labels=labels))
        self._n += 1

    def log_event(self, text: str, *, warn: bool = False, sim_time_s: float | None = None) -> None:
        self._rec.log_event(text, warn=warn, sim_time_s=sim_time_s)
