"""Controllers and kinematic solvers: CLIK with null-space optimisation (``clik``)."""
