"""diffcell.envs: learning environments of the cell (JAX-native cores and Gymnasium adapters).

Installed from the repository's ``envs/`` folder as ``diffcell.envs``. Environments are added
by the drilling and thermal-monitoring work; importing this package registers them with
Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS"]

ENV_IDS = ("diffcell/DrillingForce-v0",)

# Re-importing must not re-register (gymnasium warns on overrides).
if "diffcell/DrillingForce-v0" not in registry:
    register(
        id="diffcell/DrillingForce-v0",
        entry_point="diffcell.envs.gym:DrillingForceEnv",
        vector_entry_point="diffcell.envs.gym:DrillingForceVectorEnv",
    )
