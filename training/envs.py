"""Training views of the registered environments: one :class:`Task` per (env id, settings), with
the adapters the learners need.

* :class:`Task` -- the JAX-native core of a registered id (the ``core`` of its Gymnasium
  ``vector_entry_point``, so SB3, Brax and the evaluation jobs run the *same* env definition),
  plus a fixed affine observation scaling and the optional residual on top of the classical
  controller. Pure ``reset(key)`` / ``step(state, action)``; ``observe(state)`` gives the
  policy's input (scaled observation).
* :class:`JaxVecEnv` -- a stable-baselines3 ``VecEnv`` stepping all environments as one jitted,
  ``vmap``-ed program with SB3's same-step autoreset (``terminal_observation`` in ``info``; the
  reset is computed only when an episode ended, under ``lax.cond``).
* :func:`brax_env` -- the same task behind brax's ``Env`` interface (``brax.envs.base``) for
  ``brax.training.agents.ppo``.

Residual actions (``residual_scale``): the policy's action ``a`` in [-1, 1] corrects the
classical controller. ``DrillingForce-v0`` and ``JigInsertion-v0`` have it in the env
(``DrillingConfig.residual``: pose correction ``(classical + s a) * bounds``, the compensator
state in the env state); ``ThermalMonitoring-v0`` (a stateless classical law) gets it here:
``clip(classical(obs) + s a, -1, 1)``. Either way the observation is the env's own.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from diffcell.envs.drilling import select_states

__all__ = ["Task", "make_task", "JaxVecEnv", "brax_env", "rollout_episodes", "ENV_FAMILY"]

# Which core family each registered id belongs to (how to read its state).
ENV_FAMILY = {
    "diffcell/DrillingForce-v0": "drilling",
    "diffcell/JigInsertion-v0": "drilling",
    "diffcell/ThermalMonitoring-v0": "thermal",
}


def _thermal_scaling(core) -> tuple[np.ndarray, np.ndarray]:
    """(shift, scale) of the thermal observation (:data:`diffcell.control.servoing.OBS_FIELDS`):
    pixels about the principal point / half the image, variances / 200 px^2, temperature about
    ambient / 50 K, joint rates / 3.5 rad/s, distance / 0.5 m, time / 20 s."""
    from diffcell.control.servoing import OBS_FIELDS

    cam, amb = core.camera, core.params.heat.ambient
    half = 0.5 * max(cam.width, cam.height)
    c = np.array([float(cam.cx), float(cam.cy)])
    per = {"ellipse": (0.0, 1.0), "points": (np.tile(c, 3), half), "mean": (c, half), "variance": (0.0, 200.0),
           "visible": (0.0, 1.0), "t_max": (amb, 50.0), "q": (0.0, 1.0), "qd": (0.0, 3.5),
           "distance": (0.0, 0.5), "obstacle": (0.0, 1.0), "time": (0.0, core.params.episode_time)}
    shift, scale = [], []
    for name, n in OBS_FIELDS:
        s, k = per[name]
        shift.append(np.broadcast_to(np.asarray(s, float), (n,)))
        scale.append(np.broadcast_to(np.asarray(k, float), (n,)))
    return np.concatenate(shift), np.concatenate(scale)


@dataclasses.dataclass(eq=False)
class Task:
    """A registered env as the learners see it (build with :func:`make_task`).

    Attributes:
      env_id, env_kwargs: the registered id and its keyword settings (JSON-ready);
      residual_scale: None, or the residual's scale s (see the module docstring);
      core: the JAX-native core; family: ``"drilling"`` or ``"thermal"``;
      obs_size, action_size, max_steps: sizes and the episode length (steps);
      obs_shift, obs_scale: (obs_size,) float32, policy input = (obs - shift) / scale.
    """

    env_id: str
    env_kwargs: dict
    residual_scale: float | None
    core: Any
    family: str
    obs_size: int
    action_size: int
    max_steps: int
    obs_shift: np.ndarray
    obs_scale: np.ndarray
    classical: Any = None

    # -------------------------------------------------------------- pure API
    def reset(self, key):
        return self.core.reset(key)

    def step(self, state, action):
        if self.classical is not None:  # thermal residual: on top of the stateless classical law
            a = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
            action = jnp.clip(self.classical(state.obs) + self.residual_scale * a, -1.0, 1.0)
        return self.core.step(state, action)

    def observe(self, state):
        """Policy input (..., obs_size) float32: the scaled observation."""
        return ((state.obs - self.obs_shift) / self.obs_scale).astype(jnp.float32)

    def metrics(self, state) -> dict:
        return state.metrics if self.family == "drilling" else state.info

    def success(self, state):
        """Per-step success flag: drilling through within the limits (drilling, jig); the whole
        scenario monitored without collision or a lost view (thermal: truncated, not terminated)."""
        if self.family == "drilling":
            return state.metrics["success"] > 0
        return state.truncated & ~state.terminated

    def done(self, state):
        return state.terminated | state.truncated

    def describe(self) -> dict:
        return {"env_id": self.env_id, "env_kwargs": self.env_kwargs, "residual_scale": self.residual_scale}


def _freeze(kwargs: dict) -> str:
    return json.dumps(kwargs, sort_keys=True)


@functools.lru_cache(maxsize=16)
def _cached_task(env_id: str, kwargs_json: str, residual_scale: float | None) -> Task:
    import diffcell.envs  # noqa: F401  (registers the ids)
    from gymnasium.envs.registration import load_env_creator, registry

    if env_id not in ENV_FAMILY:
        raise ValueError(f"unknown environment {env_id!r}; expected one of {sorted(ENV_FAMILY)}")
    family = ENV_FAMILY[env_id]
    kwargs = json.loads(kwargs_json)
    if residual_scale is not None and family == "drilling":
        if "residual" in kwargs or "residual_scale" in kwargs:
            raise ValueError("set the residual with the training config's 'residual' key, not in env_kwargs")
        kwargs = {**kwargs, "residual": True, "residual_scale": residual_scale}
    vector_cls = load_env_creator(registry[env_id].vector_entry_point)
    try:
        core = vector_cls(num_envs=1, **kwargs).core
    except (TypeError, ValueError) as exc:
        raise ValueError(f"env_kwargs for {env_id}: {exc}") from None
    if family == "drilling":
        shift, scale = np.zeros(core.observation_size), np.ones(core.observation_size)
        max_steps, classical = core.config.max_steps, None
    else:
        if core.params.render_image:
            raise ValueError("training on rendered thermal images is not supported: set render_image false")
        shift, scale = _thermal_scaling(core)
        max_steps = core.params.max_steps
        classical = core.controller() if residual_scale is not None else None
    return Task(env_id=env_id, env_kwargs=json.loads(kwargs_json), residual_scale=residual_scale, core=core,
                family=family, obs_size=int(core.observation_size), action_size=int(core.action_size),
                max_steps=int(max_steps), obs_shift=shift.astype(np.float32), obs_scale=scale.astype(np.float32),
                classical=classical)


def make_task(env_id: str, env_kwargs: dict | None = None, residual_scale: float | None = None) -> Task:
    """The :class:`Task` of a registered id (cached: the same settings share compiled programs).

    Raises:
      ValueError: unknown id, or settings the env rejects (the message names them).
    """
    if residual_scale is not None and not residual_scale > 0:
        raise ValueError(f"residual scale must be positive, got {residual_scale}")
    return _cached_task(env_id, _freeze(dict(env_kwargs or {})), None if residual_scale is None else float(residual_scale))


# ---------------------------------------------------------------------- evaluation rollouts


def rollout_episodes(task: Task, act, keys, steps: int | None = None):
    """Run one episode per key with ``act(obs_scaled (B, obs)) -> action (B, act)``; the batch is
    ``vmap``-ed, time is ``lax.scan``-ed, steps after an episode ends do not count.

    Returns a dict of (B,) arrays: ``return`` (sum of rewards), ``length`` (steps), ``success``.
    Pure: ``jax.jit`` it with ``act`` closed over or passed through ``functools.partial``.
    """
    steps = steps or task.max_steps
    s0 = jax.vmap(task.reset)(keys)
    b = keys.shape[0]
    z = jnp.zeros(b, jnp.float32)

    def body(carry, _):
        s, ret, length, succ, alive = carry
        s = jax.vmap(task.step)(s, act(task.observe(s)))
        ret = ret + jnp.where(alive, s.reward, 0.0)
        length = length + alive
        succ = succ | (alive & jax.vmap(task.success)(s))
        alive = alive & ~jax.vmap(task.done)(s)
        return (s, ret, length, succ, alive), None

    init = (s0, z, jnp.zeros(b, jnp.int32), jnp.zeros(b, bool), jnp.ones(b, bool))
    (_, ret, length, succ, _), _ = jax.lax.scan(body, init, None, length=steps)
    return {"return": ret, "length": length, "success": succ}


# ---------------------------------------------------------------------- stable-baselines3


def _make_vec_env_class():
    import gymnasium as gym
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class _JaxVecEnv(VecEnv):
        """``num_envs`` copies of a :class:`Task` as one SB3 ``VecEnv`` (one jitted batched step)."""

        def __init__(self, task: Task, num_envs: int, seed: int = 0):
            if num_envs < 1:
                raise ValueError(f"num_envs must be >= 1, got {num_envs}")
            self.task = task
            obs_space = gym.spaces.Box(-np.inf, np.inf, (task.obs_size,), np.float32)
            act_space = gym.spaces.Box(-1.0, 1.0, (task.action_size,), np.float32)
            super().__init__(num_envs, obs_space, act_space)
            self._key = jax.random.PRNGKey(seed)
            self._state = None
            self._actions = None
            self._reset_batch, self._step_batch = _vec_programs(task, num_envs)

        def reset(self):
            if self._seeds[0] is not None:
                self._key = jax.random.PRNGKey(int(self._seeds[0]))
            self._reset_seeds()
            self._key, k = jax.random.split(self._key)
            self._state, obs = self._reset_batch(k)
            self.reset_infos = [{} for _ in range(self.num_envs)]
            return np.asarray(obs)

        def step_async(self, actions):
            self._actions = np.asarray(actions, np.float32).reshape(self.num_envs, self.task.action_size)

        def step_wait(self):
            if self._state is None:
                raise RuntimeError("call reset() before step()")
            self._key, k = jax.random.split(self._key)
            self._state, out = self._step_batch(self._state, jnp.asarray(self._actions), k)
            obs, reward, term, trunc, terminal_obs, success = (np.asarray(x) for x in out)
            dones = term | trunc
            infos = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i] = {"terminal_observation": terminal_obs[i], "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                            "is_success": bool(success[i])}
            return obs, reward.astype(np.float32), dones, infos

        def close(self):
            self._state = None

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise AttributeError(f"JaxVecEnv steps one batched JAX core: it has no per-environment "
                                 f"method {method_name!r}")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._get_indices(indices))

    return _JaxVecEnv


@functools.lru_cache(maxsize=32)
def _vec_programs(task: Task, n: int):
    """Jitted (reset(key) -> (state, obs), step(state, actions, key) -> (state, outputs))."""

    def reset(key):
        s = jax.vmap(task.reset)(jax.random.split(key, n))
        return s, task.observe(s)

    def step(s, actions, key):
        stepped = jax.vmap(task.step)(s, actions)
        term, trunc = stepped.terminated, stepped.truncated
        done = term | trunc

        def fresh():
            new = jax.vmap(task.reset)(jax.random.split(key, n))
            return jax.vmap(select_states)(done, new, stepped)  # MJX-Warp data: Data.where

        # Episodes are long (hundreds of steps): compute resets only on the steps that need one.
        nxt = jax.lax.cond(jnp.any(done), fresh, lambda: stepped)
        return nxt, (task.observe(nxt), stepped.reward, term, trunc, task.observe(stepped),
                     jax.vmap(task.success)(stepped))

    return jax.jit(reset), jax.jit(step)


def JaxVecEnv(task: Task, num_envs: int, seed: int = 0):
    """An SB3 ``VecEnv`` of ``num_envs`` copies of ``task`` (imports SB3 lazily)."""
    global _JAX_VEC_ENV
    try:
        cls = _JAX_VEC_ENV
    except NameError:
        cls = _JAX_VEC_ENV = _make_vec_env_class()
    return cls(task, num_envs, seed)


# ---------------------------------------------------------------------- brax


def brax_env(task: Task):
    """``task`` behind ``brax.envs.base.Env`` (``pipeline_state`` is the core's state; ``metrics``
    carries the per-step success flag, so brax's evaluator reports ``eval/episode_success``)."""
    from brax.envs.base import Env, State

    if getattr(getattr(task.core, "config", None), "mjx_impl", "jax") != "jax":
        # brax's AutoResetWrapper merges states with a plain where, which would mix up
        # MJX-Warp's batch-wide contact buffers.
        raise ValueError("Brax training needs mjx_impl='jax' (MJX-Warp data cannot go through brax's "
                         "auto-reset wrapper); SB3 training and evaluation take mjx_impl='warp'")

    class DiffcellBraxEnv(Env):
        def __init__(self, task):
            self.task = task

        def reset(self, rng):
            s = self.task.reset(rng)
            z = jnp.zeros((), jnp.float32)
            return State(pipeline_state=s, obs=self.task.observe(s), reward=z, done=z,
                         metrics={"success": z}, info={})

        def step(self, state, action):
            s = self.task.step(state.pipeline_state, action)
            return state.replace(pipeline_state=s, obs=self.task.observe(s), reward=s.reward.astype(jnp.float32),
                                 done=self.task.done(s).astype(jnp.float32),
                                 metrics={**state.metrics, "success": self.task.success(s).astype(jnp.float32)})

        @property
        def observation_size(self):
            return self.task.obs_size

        @property
        def action_size(self):
            return self.task.action_size

        @property
        def backend(self):
            return "jax"

    return DiffcellBraxEnv(task)
