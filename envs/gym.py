"""Gymnasium adapters of the JAX-native environment cores.

The ``JigInsertion-v0`` classes are the same adapters over :class:`diffcell.envs.jig.JigInsertionEnv`.

* :class:`DrillingForceEnv` -- one environment, numpy in and out (``gymnasium.make``);
* :class:`DrillingForceVectorEnv` -- ``num_envs`` environments in one ``vmap``-ed, jit-compiled
  step (``gymnasium.make_vec(..., vectorization_mode="vector_entry_point")``, the default for
  these ids). Autoreset follows Gymnasium's default ``NEXT_STEP`` mode: the step after an episode
  ends resets that sub-environment (its action is ignored, reward 0, not terminated).

Both take either a :class:`diffcell.envs.drilling.DrillingConfig` (``config=``) or its fields as
keyword arguments, e.g. ``gymnasium.make("diffcell/DrillingForce-v0", misalignment_deg=(0, 5))``.
Episode limits come from the config (``max_steps``), so no ``TimeLimit`` wrapper is registered.
"""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from diffcell.envs.drilling import ACTION_SIZE, OBS_SIZE, DrillingConfig, DrillingEnv, select_states
from diffcell.envs.jig import JigConfig, JigInsertionEnv

__all__ = ["DrillingForceEnv", "DrillingForceVectorEnv", "JigInsertionGymEnv", "JigInsertionVectorEnv",
           "make_config"]


def make_config(config=None, config_class=DrillingConfig, **kwargs):
    """A config from an optional base and field overrides (lists become tuples)."""
    base = config if config is not None else config_class()
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()}
    unknown = sorted(set(kwargs) - {f.name for f in dataclasses.fields(type(base))})
    if unknown:
        raise TypeError(f"unknown {type(base).__name__} field(s) {unknown}")
    return dataclasses.replace(base, **kwargs)


def _info(state, batched: bool) -> dict:
    info = {k: np.asarray(v) for k, v in state.metrics.items()}
    if not batched:
        info = {k: float(v) for k, v in info.items()}
    return info


class DrillingForceEnv(gym.Env):
    """``diffcell/DrillingForce-v0``: one drilling episode per reset (see :mod:`diffcell.envs.drilling`).

    Observation ``Box(-inf, inf, (24,), float32)``, action ``Box(-1, 1, (6,), float32)``;
    ``info`` carries the step's metrics (forces N, moments N·m, misalignment deg, skating mm...).
    """

    metadata = {"render_modes": []}
    core_class, config_class = DrillingEnv, DrillingConfig

    def __init__(self, config: DrillingConfig | None = None, render_mode=None, **kwargs):
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} has no render modes")
        self.config = make_config(config, self.config_class, **kwargs)
        if getattr(self.config, "mjx_impl", "jax") == "warp":  # one env: MJX-Warp's contact buffer for one world
            self.config = dataclasses.replace(self.config, mjx_worlds=1)
        self.core = self.core_class(self.config)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self._reset = jax.jit(self.core.reset)
        self._step = jax.jit(self.core.step)
        self._state = None
        self._key = jax.random.PRNGKey(0)

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        self._key, k = jax.random.split(self._key)
        self._state = self._reset(k)
        return np.asarray(self._state.obs, np.float32), _info(self._state, False)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if bool(self._state.done):
            raise RuntimeError("the episode has ended: call reset()")
        a = np.asarray(action, np.float32)
        if a.shape != (ACTION_SIZE,):
            raise ValueError(f"action must have shape ({ACTION_SIZE},), got {a.shape}")
        self._state = self._step(self._state, jnp.asarray(a))
        s = self._state
        return (np.asarray(s.obs, np.float32), float(s.reward), bool(s.terminated), bool(s.truncated),
                _info(s, False))


class DrillingForceVectorEnv(VectorEnv):
    """``num_envs`` drilling environments stepped as one batched JAX program (NEXT_STEP autoreset)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}
    core_class, config_class = DrillingEnv, DrillingConfig

    def __init__(self, num_envs: int = 1, config: DrillingConfig | None = None, render_mode=None, **kwargs):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if render_mode is not None:
            raise ValueError(f"{type(self).__name__} has no render modes")
        kwargs.pop("max_episode_steps", None)  # episode length is the config's max_steps
        self.config = make_config(config, self.config_class, **kwargs)
        if getattr(self.config, "mjx_impl", "jax") == "warp":  # MJX-Warp's contact buffer: this batch
            self.config = dataclasses.replace(self.config, mjx_worlds=num_envs)
        self.core = self.core_class(self.config)
        self.num_envs = num_envs
        self.single_observation_space = gym.spaces.Box(-np.inf, np.inf, (OBS_SIZE,), np.float32)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (ACTION_SIZE,), np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        core = self.core

        def reset_all(keys):
            return jax.vmap(core.reset)(keys)

        def step_all(state, actions, keys):
            stepped = jax.vmap(core.step)(state, actions)
            fresh = jax.vmap(core.reset)(keys)
            # NEXT_STEP autoreset: environments that were done before this call restart instead.
            fresh = dataclasses.replace(fresh, reward=jnp.zeros_like(fresh.reward))
            return jax.vmap(select_states)(state.done, fresh, stepped)

        self._reset_all = jax.jit(reset_all)
        self._step_all = jax.jit(step_all)
        self._key = jax.random.PRNGKey(0)
        self._state = None

    def reset(self, *, seed: int | None = None, options=None):
        if seed is not None:
            self._key = jax.random.PRNGKey(seed if isinstance(seed, int) else int(seed[0]))
        self._key, k = jax.random.split(self._key)
        self._state = self._reset_all(jax.random.split(k, self.num_envs))
        return np.asarray(self._state.obs, np.float32), _info(self._state, True)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, np.float32).reshape(self.num_envs, ACTION_SIZE)
        self._key, k = jax.random.split(self._key)
        self._state = self._step_all(self._state, jnp.asarray(a), jax.random.split(k, self.num_envs))
        s = self._state
        return (np.asarray(s.obs, np.float32), np.asarray(s.reward, np.float64), np.asarray(s.terminated),
                np.asarray(s.truncated), _info(s, True))


class JigInsertionGymEnv(DrillingForceEnv):
    """``diffcell/JigInsertion-v0``: insertion into the jig bush, drilling, extraction
    (:mod:`diffcell.envs.jig`); same spaces as ``DrillingForce-v0``, ``info`` adds the phase."""

    core_class, config_class = JigInsertionEnv, JigConfig


class JigInsertionVectorEnv(DrillingForceVectorEnv):
    """Batched ``diffcell/JigInsertion-v0`` (NEXT_STEP autoreset)."""

    core_class, config_class = JigInsertionEnv, JigConfig
