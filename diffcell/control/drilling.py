"""The classical force/moment controller of the drilling cell (SPEC §1.4) as a policy.

``errors (f_d - f_e, mu_d - mu_e, TCP frame) -> C1..C5 -> pose correction dx -> [CLIK -> q_d]``

The controller reads the same observation a learned policy reads (the layout of
:class:`diffcell.envs.drilling.DrillingEnv`, constants below) and returns the same action, the
pose correction scaled to [-1, 1]; the environment's actuation (``T_nom · dx`` -> one CLIK
iteration per sample -> joint references -> 8 ms delay -> servo) is shared by both, so the
classical scheme and a policy are compared on exactly the same path. It carries its compensator
state like a recurrent policy::

    ctrl = ClassicalController.for_env(config)
    state = ctrl.init()                      # or ctrl.init((num_envs,))
    action, state = ctrl(state, obs)         # obs (..., 24) -> action (..., 6)

It is a pytree (``jit``/``vmap`` friendly; batch dimensions lead). Scaling (see
:mod:`diffcell.control.force`): compensator output ``u_i`` -> ``dx_i = g_i u_i / K_i`` with the
nominal stiffness of the channel: ``K`` (normal), ``K_t`` (tangential) and the pressure foot's
``k_rot = K r_f^2 / 4`` (moments). ``mu_z`` and the rotation about the drill axis are not
controlled (SPEC: no compensator, it does not respond).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from diffcell.control.force import LOOP_NAMES, PLANT_GAINS, CompensatorBank, bank_init, bank_step, compensator_bank

__all__ = ["ClassicalController", "FORCE_SCALE", "MOMENT_SCALE", "POSITION_SCALE", "ANGLE_SCALE", "OBS_SIZE",
           "ACTION_SIZE"]

# Observation layout shared with diffcell.envs.drilling: [wrench/scale (6), set-points/scale (6),
# pose error (6), previous action (6)].
OBS_SIZE = 24
ACTION_SIZE = 6
FORCE_SCALE = 100.0  # N
MOMENT_SCALE = 5.0  # N·m
POSITION_SCALE = 0.01  # m
ANGLE_SCALE = 0.1  # rad


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)  # identity hash: ``jax.jit(controller)`` works
class ClassicalController:
    """Five SISO compensators on the TCP-frame wrench errors -> bounded pose correction.

    Attributes:
      bank: the Tustin-discretised compensators (:func:`compensator_bank`).
      scale: (5,) compensator output -> pose correction (m/u or rad/u) for f_x, f_y, f_z, mu_x, mu_y.
      bounds: (6,) action bounds (m, m, m, rad, rad, rad): action = dx / bounds, clipped.
    """

    bank: CompensatorBank
    scale: jax.Array
    bounds: jax.Array

    @classmethod
    def for_env(cls, config, dtype=jnp.float32) -> "ClassicalController":
        """Controller for a :class:`diffcell.envs.drilling.DrillingConfig` (uses its nominal
        stiffness and foot radius, not the per-episode randomised values)."""
        K = config.nominal_stiffness
        Kt = config.tangential_ratio * K
        k_rot = K * config.nominal_foot_radius**2 / 4.0
        nominal = {"f_x": Kt, "f_y": Kt, "f_z": K, "mu_x": k_rot, "mu_y": k_rot}
        scale = jnp.asarray([PLANT_GAINS[n] / nominal[n] for n in LOOP_NAMES], dtype)
        bounds = jnp.asarray([config.action_position] * 3 + [config.action_angle] * 3, dtype)
        return cls(bank=compensator_bank(config.dt, dtype), scale=scale, bounds=bounds)

    def init(self, batch_shape=()) -> jax.Array:
        """Zero compensator state (*batch_shape, 5, n)."""
        return bank_init(self.bank, batch_shape)

    def errors(self, obs):
        """Set-point minus measurement (..., 5): f_x, f_y, f_z (N), mu_x, mu_y (N·m)."""
        scale = jnp.asarray([FORCE_SCALE] * 3 + [MOMENT_SCALE] * 3, obs.dtype)
        wrench = obs[..., 0:6] * scale
        setp = obs[..., 6:12] * scale
        e = setp - wrench
        return jnp.concatenate([e[..., :3], e[..., 3:5]], axis=-1)

    def pose_correction(self, state, obs):
        """(new state, dx (..., 6) m and rad in the TCP frame)."""
        state, u = bank_step(self.bank, state, self.errors(obs))
        d = u * self.scale
        dx = jnp.concatenate([d[..., :3], d[..., 3:5], jnp.zeros_like(d[..., :1])], axis=-1)
        return state, dx

    def __call__(self, state, obs):
        """Policy call: ``(state, obs (..., 24)) -> (action (..., 6) in [-1, 1], new state)``."""
        state, dx = self.pose_correction(state, obs)
        return jnp.clip(dx / self.bounds, -1.0, 1.0), state
