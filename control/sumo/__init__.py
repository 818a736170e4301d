"""Eclipse SUMO as a plant of HM-VFAS (the ``hmvfas[sumo]`` extra). Only :mod:`control.sumo.api` imports SUMO;
importing this package imports nothing of it."""
