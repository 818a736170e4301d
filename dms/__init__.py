"""Driver monitoring: video sources, face stage, per-frame features, temporal driver state, calibration,
fuzzy reaction-time estimator, the pipeline and its evaluation. Never imports control, bridge, zenoh or rerun."""
