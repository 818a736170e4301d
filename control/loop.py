"""The live, step-wise controller API (called by the bridge at 1/dt Hz): one
:meth:`SharedControlLoop.step` per tick with the latest reaction-time estimate. Uses the same
:class:`~control.engine.Engine` step as offline runs."""

from __future__ import annotations

import math

from control.config import load_config
from control.controllers import check_name, make_controller
from control.engine import Engine, resolve_reaction
from control.errors import ControlError
from control.lead import LeadProfile, eq62_lead
from control.metrics import MetricsAccumulator, RunMetrics
from control.params import ControlConfig
from control.plant import Plant, PlantEnded, ProfilePlant, plant_step
from control.response import ResponseTracker, response_eta
from control.types import HELD_STOP, MRM, ControlState, DriverCondition, ModeChange, gain_names


class SharedControlLoop:
    """Closed loop of simulated lead, IDM-RTD driver and ``controller`` that advances one dt per :meth:`step`.

    ``lead``: "eq62" or a :class:`LeadProfile`; after its end the lead keeps its last speed (a_lead = 0), so a
    live session can run longer than the profile. ``plant``: the vehicle and its world (:mod:`control.plant`;
    default the built-in point mass behind ``lead``; the caller closes it). After a collision, or when the
    plant's ego left its world, the loop stops: :attr:`finished` is True and :meth:`step` returns the last
    state again without advancing.
    """

    def __init__(
        self,
        lead: LeadProfile | str = "eq62",
        controller: str = "a-ftsmc",
        config: ControlConfig | None = None,
        record: bool = True,
        plant: Plant | None = None,
    ) -> None:
        self.config = config if config is not None else load_config()
        if isinstance(lead, str):
            if lead != "eq62":
                raise ControlError(f"unknown lead profile {lead!r} (use 'eq62' or a LeadProfile)")
            lead = eq62_lead(self.config.sim.dt_s, self.config.sim.duration_s)
        if lead.dt_s != self.config.sim.dt_s:
            raise ControlError(f"lead profile dt {lead.dt_s} differs from sim.dt_s {self.config.sim.dt_s}")
        self.lead = lead
        self.controller_name = check_name(controller)
        self._ctl = make_controller(controller, self.config)
        self._engine = Engine(self.config, self._ctl, float(lead.v_mps[0]))
        self._plant: Plant = plant if plant is not None else ProfilePlant(lead)
        self._ended = False
        self._metrics = MetricsAccumulator(lead) if record else None  # O(1) memory: no step history
        self._last: ControlState | None = None
        self._response = ResponseTracker(self.config.response, self.config.sim.dt_s)

    @property
    def dt_s(self) -> float:
        return self.config.sim.dt_s

    @property
    def t_s(self) -> float:
        """Time of the next step, s."""
        return self._engine.k * self.dt_s

    @property
    def gain_names(self) -> tuple[str, ...]:
        """Names of the controller's adaptive gains (the gains of each :class:`ControlState`, in order)."""
        return tuple(gain_names(len(self._ctl.gains())))

    @property
    def finished(self) -> bool:
        return self._engine.collided or self._ended

    @property
    def plant(self) -> Plant:
        return self._plant

    @property
    def transitions(self) -> list[ModeChange]:
        """Every mode change so far (sim time, from, to, reason), for the summary and the trace."""
        return self._response.transitions

    @property
    def last_transition(self) -> ModeChange | None:
        """The mode change of the last :meth:`step`, or None."""
        return self._response.last_transition

    def step(
        self,
        reaction_time_s: float | None,
        reason: str | None = None,
        condition: DriverCondition | None = None,
    ) -> ControlState:
        """Advance one dt with the latest estimate. None, NaN, negative or infinite R means unknown: fail-safe
        (eta = 1; the simulated driver uses ``failsafe.reaction_time_s``, never the last good value).
        ``reason`` (e.g. from the :class:`~control.watchdog.Watchdog`) is reported as ``reason``; a
        valid R with a reason forces fail-safe too. ``condition``: the driver states of the same estimate
        (None = a schema-1 source: R alone decides). With a condition (and ``[response] enabled``, a machine
        controller) the driver states raise eta and an unresponsive driver starts the minimum-risk manoeuvre
        (modes ``mrm`` then ``held_stop``, hazard on; :mod:`control.response`); each mode change is in
        :attr:`transitions`."""
        if self.finished and self._last is not None:
            return self._last
        r = reaction_time_s
        valid = r is not None and math.isfinite(r) and r >= 0.0
        if valid and reason is not None:
            valid = False
        r_drv, eta, fail = resolve_reaction(r if valid else None, self.config, self._engine.driver_only)
        fault = reason
        if fail and reason is None:
            reason = "reaction time unknown" if r is None or math.isnan(r) else f"invalid reaction time {r!r}"
        # the vehicle's response (control/response.py): needs a machine and [response] enabled
        responds = self.config.response.enabled and not self._engine.driver_only
        cond = condition if responds else None
        eng = self._engine
        decision = self._response.update(
            eng.k * self.dt_s,
            valid,
            fault,
            cond,
            eng.v,
            self._last.a_applied_mps2 if self._last else 0.0,
            failsafe_reason=reason,
        )
        mode = decision.mode
        eta = response_eta(mode, eta, cond, self.config.response)
        gains = self._ctl.gains()
        try:
            out, _ = plant_step(self._engine, self._plant, r_drv, eta, self._response.stop_target_mps2)
        except PlantEnded:
            self._ended = True
            if self._last is None:
                raise
            return self._last
        if self._metrics is not None:
            self._metrics.add(out.sim_time_s, out.gap_m, out.e1_m, out.a_mps2, out.a_lead_mps2)
        state = ControlState(
            sim_time_s=out.sim_time_s,
            reaction_time_s=None if fail else r_drv,
            eta=out.eta,
            a_driver_mps2=out.a_driver_mps2,
            a_machine_mps2=out.a_machine_mps2,
            a_applied_mps2=out.a_applied_mps2,
            a_mps2=out.a_mps2,
            speed_mps=out.speed_mps,
            lead_speed_mps=out.lead_speed_mps,
            gap_m=out.gap_m,
            desired_gap_m=out.desired_gap_m,
            e1_m=out.e1_m,
            e2_mps=out.e2_mps,
            gains=gains,
            mode=mode,
            reason=decision.reason,
            collision=out.collision,
            hazard=mode in (MRM, HELD_STOP),
        )
        self._last = state
        return state

    def metrics(self) -> RunMetrics:
        """Section-4 metrics of the steps so far (windows beyond the run are reported as not settled), kept
        incrementally (:class:`~control.metrics.MetricsAccumulator`: the loop keeps no step history)."""
        if self._metrics is None:
            raise ControlError("metrics need a loop created with record=True")
        if self._metrics.n == 0:
            raise ControlError("no steps yet")
        gains = self._ctl.gains()
        return self._metrics.result(
            scenario=self.lead.name,
            controller=self.controller_name,
            reaction_time_s=None,
            collision=self._engine.collided,
            final_gains=gains if gains else None,
            label="live",
        )
