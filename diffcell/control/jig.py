"""The classical controller for drilling with a jig (``diffcell/JigInsertion-v0``): the force/moment
scheme of :class:`diffcell.control.drilling.ClassicalController` behind a sensor tare.

Why a tare: in the bush the collet has almost no rotational stiffness until it is deep in the
bore (two-point contact of a lever ``L``: ``K L^2``, 0.1 N·m/rad at ``L`` = 1 mm against the
pressure foot's 22 N·m/rad the moment loops were designed on). An F/T bias -- a few tenths of a
newton at the sensor, i.e. up to ~0.3 N·m about the TCP through the tool's lever arm -- is then
a moment error that no contact moment can null at small depth: the moment integrators tilt the
collet by several degrees, it wedges in the bore (wall penetration ~1 mm) and the drilling ends
beyond the 2 deg angularity limit. Without bias the same controller completes every episode. The
source's cell, like any force-controlled insertion, zeroes the sensor in free space before the
approach: this controller holds the start pose for ``tare_s``, averages the compensated wrench
(bias + noise; the episode starts off contact) and subtracts that estimate from every later
reading. The window is long because the moment about the TCP sees the force noise through the
tool's lever arm (0.5 N at the sensor: ~0.2 N·m per sample): on 32 episodes of the jig training
distribution (``configs/train/jig_sb3_ppo.yaml``: stiffness 0.5-2x, noise, bias, f_d 50-200 N)
the cycle succeeds in 0/32 without tare, 20/32 with 0.1 s, 30/32 with 0.3 s, 31/32 with 0.5 s
(the default; the rest end beyond 2 deg while cutting). The phases and their set-points (insertion, drilling, extraction) come from the
observation, which the environment sequences; the controller follows them (``f_d`` channel).

Same interface as the learned policies and :class:`ClassicalController` (a pytree, ``jit`` /
``vmap`` friendly, batch dimensions lead)::

    ctrl = JigController.for_env(config)
    state = ctrl.init()                      # or ctrl.init((num_envs,))
    action, state = ctrl(state, obs)         # obs (..., 24) -> action (..., 6)
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from diffcell.control.drilling import ClassicalController, ControllerState

__all__ = ["JigController", "JigControllerState", "TARE_TIME"]

TARE_TIME = 0.5  # s, free-space averaging before the approach (250 samples at 2 ms; assumed)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class JigControllerState:
    """State of :class:`JigController` (batch dimensions lead).

    Attributes:
      inner: the force/moment controller's state; bias: (..., 6) tare estimate of the wrench
        observation (observation units: wrench / scales); count: (...,) int32 samples seen.
    """

    inner: ControllerState
    bias: jax.Array
    count: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)  # identity hash: ``jax.jit(controller)`` works
class JigController:
    """Tare for ``tare_steps`` samples (holding the start pose), then the classical scheme on the
    tared wrench.

    Attributes:
      classical: the force/moment controller (:meth:`ClassicalController.for_env`).
      tare_steps: () int32, samples averaged (0: no tare, the plain classical controller); a
        pytree leaf, so controllers with different windows ``vmap`` together.
    """

    classical: ClassicalController
    tare_steps: jax.Array

    @classmethod
    def for_env(cls, config, dtype=jnp.float32, tare_s: float = TARE_TIME, **contact) -> "JigController":
        """Controller for a :class:`diffcell.envs.jig.JigConfig` (or any ``DrillingConfig``);
        ``tare_s`` (s) the tare window, ``contact`` as in :meth:`ClassicalController.for_env`."""
        if not (math.isfinite(tare_s) and tare_s >= 0):
            raise ValueError(f"JigController.for_env: tare_s must be a finite time >= 0 s, got {tare_s}")
        return cls(classical=ClassicalController.for_env(config, dtype, **contact),
                   tare_steps=jnp.asarray(int(round(tare_s / config.dt)), jnp.int32))

    def init(self, batch_shape=()) -> JigControllerState:
        batch_shape = tuple(batch_shape)
        dtype = self.classical.bank.B.dtype
        return JigControllerState(inner=self.classical.init(batch_shape), bias=jnp.zeros((*batch_shape, 6), dtype),
                                  count=jnp.zeros(batch_shape, jnp.int32))

    def __call__(self, state: JigControllerState, obs):
        """``(state, obs (..., 24)) -> (action (..., 6) in [-1, 1], new state)``."""
        taring = state.count < self.tare_steps
        n = (state.count + 1).astype(obs.dtype)[..., None]
        bias = jnp.where(taring[..., None], state.bias + (obs[..., 0:6] - state.bias) / n, state.bias)
        tared = jnp.concatenate([obs[..., 0:6] - bias, obs[..., 6:]], axis=-1)
        action, inner = self.classical(state.inner, tared)
        # While taring: hold the start pose (zero correction) and keep the compensators at rest.
        action = jnp.where(taring[..., None], jnp.zeros_like(action), action)
        inner = jax.tree_util.tree_map(
            lambda old, new: jnp.where(taring.reshape(taring.shape + (1,) * (new.ndim - taring.ndim)), old, new),
            state.inner, inner)
        count = jnp.minimum(state.count + 1, self.tare_steps)
        return action, JigControllerState(inner=inner, bias=bias, count=count)
