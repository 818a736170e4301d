"""Leaf infrastructure shared by every package: atomic file writes (:mod:`infra.atomic`) and the typed TOML
configuration mechanism (:mod:`infra.tomlconfig`).

Standard library only, and it imports no HM-VFAS package: models, dms, control and bridge may all import it
(tests/test_architecture.py checks both directions), so it never couples the rooms to each other."""
