"""The parts of the temporal driver state, each with one job, behind :class:`dms.state.temporal.DriverMonitor`.

- :mod:`dms.state.config`: :class:`TemporalConfig`, the thresholds and windows (``[temporal]``);
- :mod:`dms.state.events`: :class:`DriverEvent` (a completed event) and the open :class:`Episode`;
- :mod:`dms.state.calibration`: the per-driver baselines from the first seconds of valid frames;
- :mod:`dms.state.eyes`: eye closure, blinks, long closures, PERCLOS, blink rate, open-level drift;
- :mod:`dms.state.mouth`: yawns and talking (mouth-movement reversals);
- :mod:`dms.state.head`: looking away (head pose against the driver's neutral pose, :mod:`dms.state.attention`);
- :mod:`dms.state.attention`: the driver's neutral pose (learnt by the temporal monitor), road zone, glances,
  time-sharing;
- after the temporal monitor, the driver states (issue 14): :mod:`dms.state.states_config` (``[states]``),
  :mod:`dms.state.awareness` (awareness budget, warning levels) and :mod:`dms.state.driver_states`
  (:class:`DriverStatesTracker`, ``DriverStatus``, events).
"""
