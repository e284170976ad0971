"""diffcell.envs: learning environments of the cell (JAX-native cores and Gymnasium adapters).

Installed from the repository's ``envs/`` folder as ``diffcell.envs``. Environments are added
by the drilling and thermal-monitoring work; importing this package registers them with
Gymnasium.
"""

from gymnasium.envs.registration import register, registry

__all__ = ["ENV_IDS"]

ENV_IDS = ("diffcell/DrillingForce-v0", "diffcell/JigInsertion-v0")

_ENTRY_POINTS = {
    "diffcell/DrillingForce-v0": ("diffcell.envs.gym:DrillingForceEnv", "diffcell.envs.gym:DrillingForceVectorEnv"),
    "diffcell/JigInsertion-v0": ("diffcell.envs.gym:JigInsertionGymEnv", "diffcell.envs.gym:JigInsertionVectorEnv"),
}
for _id, (_single, _vector) in _ENTRY_POINTS.items():
    if _id not in registry:  # re-importing must not re-register (gymnasium warns on overrides)
        register(id=_id, entry_point=_single, vector_entry_point=_vector)
