"""Vehicle following: IDM, IDM-RTD, authority allocation, A-FTSMC and baselines, plant, scenarios, metrics,
sweeps and plots. Imports numpy, scipy and matplotlib only: never dms, models, torch, zenoh or rerun.

Note: the PyPI package python-control also imports as ``control``; HM-VFAS never depends on it."""
