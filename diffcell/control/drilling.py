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

from diffcell.control.clik import rotvec_matrix
from diffcell.control.force import LOOP_NAMES, PLANT_GAINS, CompensatorBank, bank_init, bank_step, compensator_bank
from diffcell.precision import full_matmul_precision

__all__ = ["ClassicalController", "ControllerState", "CONTACT_FORCE", "ALIGN_MOMENT", "RAMP_TIME",
           "MAX_ROTATION_RATE", "MJX_CONTACT_FORCE", "FORCE_SCALE", "MOMENT_SCALE", "POSITION_SCALE", "ANGLE_SCALE", "OBS_SIZE",
           "ACTION_SIZE"]

# Observation layout shared with diffcell.envs.drilling: [wrench/scale (6), set-points/scale (6),
# pose error (6), previous action (6)].
OBS_SIZE = 24
ACTION_SIZE = 6
FORCE_SCALE = 100.0  # N
MOMENT_SCALE = 5.0  # N·m
POSITION_SCALE = 0.01  # m
ANGLE_SCALE = 0.1  # rad

# Contact handling of the classical controller (assumed; see ClassicalController and docs/drilling.md):
CONTACT_FORCE = 40.0  # N, the approach and first-contact force before the thrust builds up
ALIGN_MOMENT = 1.0  # N·m, the thrust stops rising while |mu_xy| is at or above this
RAMP_TIME = 0.15  # s, from 0 to f_d while aligned
MAX_ROTATION_RATE = 0.6  # rad/s, limit of the orientation correction
MJX_CONTACT_FORCE = 100.0  # N, contact_force on the MJX physics (rigid pressure foot, see for_env)


def _rotvec(R):
    """Rotation vector (3,) rad of a rotation matrix (3, 3) (angles below pi; smooth at 0)."""
    c = jnp.clip((jnp.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    th = jnp.arccos(c)
    small = th < 1e-4
    v = jnp.stack([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return jnp.where(small, 0.5, th / (2.0 * jnp.sin(jnp.where(small, 1.0, th)))) * v


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ControllerState:
    """State of :class:`ClassicalController` (a pytree; batch dimensions lead).

    Attributes:
      x: (..., 5, n) compensator states; u: (..., 5) previous compensator outputs;
      dp: (..., 3) commanded TCP position relative to the nominal pose (m, nominal TCP axes);
      R: (..., 3, 3) commanded TCP orientation relative to the nominal pose;
      f_ref: (...,) normal-force reference (N) the f_z loop tracks (contact phase, ramp);
      touched: (...,) bool, contact detected (latched).
    """

    x: jax.Array
    u: jax.Array
    dp: jax.Array
    R: jax.Array
    f_ref: jax.Array
    touched: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)  # identity hash: ``jax.jit(controller)`` works
class ClassicalController:
    """Five SISO compensators on the TCP-frame wrench errors -> bounded pose correction, with the
    source's contact handling (approach, align, then press).

    * **Velocity form in the current tool frame.** Each sample the compensators' output increment
      ``u_k - u_{k-1}`` (times ``scale``) is applied in the *commanded* TCP frame: the f_z
      channel always pushes along the current drill axis, and a rotation turns about the tool
      tip without dragging the accumulated push along the initial, misaligned axis. (For a
      fixed orientation this is the positional form ``dx = scale * u``.)
    * **Approach and contact.** Until contact is detected (measured f_z above half of
      ``f_c = min(contact_force, f_d)``) the f_z loop tracks ``f_c`` instead of ``f_d``: the
      approach speed, hence the impact, does not grow with the thrust set-point.
    * **Align, then press.** After contact the reference rises towards ``f_d`` at ``f_d /
      ramp_time`` N/s, scaled by ``max(0, 1 - |mu_xy| / align_moment)``: the thrust builds up as
      the moment loops align the drill with the panel normal, not before. A lower set-point
      (e.g. the jig's extraction) is followed at once.
    * **Reorientation rate.** The orientation increment is limited to ``max_rotation_rate``: the
      joints follow their references through the 8 ms delay and the ~60 rad/s servo, and a fast
      reorientation about the tool tip (several joints swinging in opposite directions near the
      wrist) sweeps the tip sideways on the panel -- a few tenths of a millimetre, i.e. tens of
      newtons of tangential force on a stiff contact.

    Attributes:
      bank: the Tustin-discretised compensators (:func:`compensator_bank`).
      scale: (5,) compensator output -> pose correction (m/u or rad/u) for f_x, f_y, f_z, mu_x, mu_y.
      bounds: (6,) action bounds (m, m, m, rad, rad, rad): action = dx / bounds, clipped.
      dt: sample time (s); contact_force (N), align_moment (N·m), ramp_time (s),
        max_rotation_rate (rad/s): the contact handling above.
    """

    bank: CompensatorBank
    scale: jax.Array
    bounds: jax.Array
    dt: float = dataclasses.field(default=0.002, metadata={"static": True})
    contact_force: float = dataclasses.field(default=CONTACT_FORCE, metadata={"static": True})
    align_moment: float = dataclasses.field(default=ALIGN_MOMENT, metadata={"static": True})
    ramp_time: float = dataclasses.field(default=RAMP_TIME, metadata={"static": True})
    max_rotation_rate: float = dataclasses.field(default=MAX_ROTATION_RATE, metadata={"static": True})

    @classmethod
    def for_env(cls, config, dtype=jnp.float32, **contact) -> "ClassicalController":
        """Controller for a :class:`diffcell.envs.drilling.DrillingConfig` (uses its nominal
        stiffness and foot radius, not the per-episode randomised values). ``contact`` overrides
        ``contact_force``, ``align_moment``, ``ramp_time``, ``max_rotation_rate``.

        On the MJX physics (``config.physics == "mjx"``) ``contact_force`` defaults to
        :data:`MJX_CONTACT_FORCE`: there the pressure foot is rigid, so a tilted tool carries the
        contact force on its rim, and aligning (a rotation about the tip) lifts the rim; the rim
        force settles at a fraction of the contact-force set-point, and with 40 N the moment
        (``r_f f_rim``) is too small to align 10-15 degrees within a second. The compensators are
        unchanged."""
        K = config.nominal_stiffness
        Kt = config.tangential_ratio * K
        k_rot = K * config.nominal_foot_radius**2 / 4.0
        nominal = {"f_x": Kt, "f_y": Kt, "f_z": K, "mu_x": k_rot, "mu_y": k_rot}
        scale = jnp.asarray([PLANT_GAINS[n] / nominal[n] for n in LOOP_NAMES], dtype)
        bounds = jnp.asarray([config.action_position] * 3 + [config.action_angle] * 3, dtype)
        unknown = sorted(set(contact) - {"contact_force", "align_moment", "ramp_time", "max_rotation_rate"})
        if unknown:
            raise TypeError(f"ClassicalController.for_env: unknown option(s) {unknown}")
        if getattr(config, "physics", "reduced") == "mjx":
            contact.setdefault("contact_force", MJX_CONTACT_FORCE)
        for k, v in contact.items():
            if not v > 0:
                raise ValueError(f"ClassicalController.for_env: {k} must be > 0, got {v}")
        return cls(bank=compensator_bank(config.dt, dtype), scale=scale, bounds=bounds, dt=float(config.dt),
                   **{k: float(v) for k, v in contact.items()})

    def init(self, batch_shape=()) -> ControllerState:
        """Zero compensator state, nominal pose, no contact yet (batch dimensions ``batch_shape``)."""
        dtype = self.bank.B.dtype
        batch_shape = tuple(batch_shape)
        return ControllerState(
            x=bank_init(self.bank, batch_shape), u=jnp.zeros((*batch_shape, len(LOOP_NAMES)), dtype),
            dp=jnp.zeros((*batch_shape, 3), dtype), R=jnp.broadcast_to(jnp.eye(3, dtype=dtype), (*batch_shape, 3, 3)),
            f_ref=jnp.zeros(batch_shape, dtype), touched=jnp.zeros(batch_shape, bool))

    def errors(self, obs, f_ref=None):
        """Set-point minus measurement (..., 5): f_x, f_y, f_z (N), mu_x, mu_y (N·m); ``f_ref``
        (...,) replaces the observed normal-force set-point when given."""
        scale = jnp.asarray([FORCE_SCALE] * 3 + [MOMENT_SCALE] * 3, obs.dtype)
        wrench = obs[..., 0:6] * scale
        setp = obs[..., 6:12] * scale
        if f_ref is not None:
            setp = setp.at[..., 2].set(f_ref)
        e = setp - wrench
        return jnp.concatenate([e[..., :3], e[..., 3:5]], axis=-1)

    def force_reference(self, state: ControllerState, obs):
        """(touched, f_ref) of this sample: the contact phase (see the class docstring)."""
        f_d = obs[..., 8] * FORCE_SCALE
        f_z = obs[..., 2] * FORCE_SCALE
        mu = jnp.sqrt(jnp.sum((obs[..., 3:5] * MOMENT_SCALE) ** 2, axis=-1))
        f_c = jnp.minimum(f_d, self.contact_force)
        touched = state.touched | (f_z > 0.5 * f_c)
        rise = self.dt * jnp.abs(f_d) / self.ramp_time * jnp.clip(1.0 - mu / self.align_moment, 0.0, 1.0)
        pressing = jnp.minimum(f_d, jnp.maximum(state.f_ref, f_c) + rise)
        return touched, jnp.where(touched, pressing, f_c)

    @full_matmul_precision
    def step(self, state: ControllerState, obs):
        """(new state, dx (..., 6): commanded TCP pose relative to the nominal one, m and rad)."""
        touched, f_ref = self.force_reference(state, obs)
        x, u = bank_step(self.bank, state.x, self.errors(obs, f_ref))
        du = (u - state.u) * self.scale
        dphi = jnp.concatenate([du[..., 3:5], jnp.zeros_like(du[..., :1])], axis=-1)
        norm = jnp.sqrt(jnp.sum(dphi**2, axis=-1, keepdims=True))
        dphi = dphi * jnp.minimum(1.0, self.max_rotation_rate * self.dt / jnp.maximum(norm, 1e-12))
        R = state.R @ jnp.vectorize(rotvec_matrix, signature="(3)->(3,3)")(dphi)
        dp = state.dp + jnp.einsum("...ij,...j->...i", R, du[..., :3])
        dx = jnp.concatenate([dp, jnp.vectorize(_rotvec, signature="(3,3)->(3)")(R)], axis=-1)
        return ControllerState(x=x, u=u, dp=dp, R=R, f_ref=f_ref, touched=touched), dx

    def pose_correction(self, state, obs):
        """Alias of :meth:`step`: (new state, dx (..., 6) m and rad in the nominal TCP frame)."""
        return self.step(state, obs)

    def __call__(self, state, obs):
        """Policy call: ``(state, obs (..., 24)) -> (action (..., 6) in [-1, 1], new state)``."""
        state, dx = self.step(state, obs)
        return jnp.clip(dx / self.bounds, -1.0, 1.0), state
