"""diffcell.envs: learning environments of the cell (JAX-native cores and Gymnasium adapters).

Installed from the repository's ``envs/`` folder as ``diffcell.envs``. Environments are added
by the drilling and thermal-monitoring work; importing this package registers them with
Gymnasium.
"""
