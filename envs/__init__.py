"""diffcell.envs: learning environments of the cell (JAX-native cores and Gymnasium adapters).

Installed from the repository's ``envs/`` folder as ``diffcell.envs``. Environments are added
by the drilling and thermal-monitoring work; importing this package registers them with
Gymnasium.
"""

import gymnasium as _gym

if "diffcell/ThermalMonitoring-v0" not in _gym.registry:
    _gym.register(
        id="diffcell/ThermalMonitoring-v0",
        entry_point="diffcell.envs.thermal:ThermalMonitoringEnv",
        vector_entry_point="diffcell.envs.thermal:ThermalMonitoringVectorEnv",
        disable_env_checker=True,  # the env is checked by tests/envs/test_thermal.py
    )
