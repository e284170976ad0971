"""Hexapod inverse dynamics with the legs' own masses and inertias (SPEC §2).

Method: the Lagrangian of the whole mechanism written in the platform pose ``x`` (6,) -- the
mechanism has exactly six degrees of freedom, and every body's position and orientation is a
closed-form function of ``x`` through the inverse kinematics -- differentiated with JAX:

    d/dt dL/dx' - dL/dx = J_A^T tau + Q_ext,     L = T - V,

with ``J_A = dl/dx`` and ``Q_ext`` the generalised force of the external force. Why the
Lagrangian and not Newton-Euler: with autodiff it needs only the bodies' kinematics (no
hand-derived leg accelerations, no joint-reaction bookkeeping through the universal joints),
it is exact for the full rigid-body model, including the spin a universal joint imposes on a
leg, and the power balance ``tau . l' = dE/dt - P_ext`` holds by construction (a test checks it).
``d/dt dL/dx'`` is one forward-over-reverse pass (``jvp`` of ``grad``), so no mass matrix is
formed.

Bodies (see :mod:`diffcell.hexapod.bodies`): platform (top plate + work-object), six chassis
(rotating with the leg about the universal joint at ``a_i``) and six shafts (rotating with the
leg and sliding along it). The base plate is fixed. Gravity ``g`` acts along -z.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from diffcell.hexapod.bodies import HexapodBodies, leg_home_frames, leg_rotation
from diffcell.hexapod.cases import Case
from diffcell.hexapod.geometry import INITIAL_POSE
from diffcell.hexapod.kinematics import analytic_jacobian
from diffcell.hexapod.newton_euler import leg_forces_and_lengths, platform_motion
from diffcell.spatial import xyz_to_matrix

__all__ = ["GRAVITY", "body_states", "energies", "generalized_forces", "inverse_dynamics",
           "inverse_dynamics_at", "mechanical_power"]

GRAVITY = 9.81  # m/s^2


def body_states(A, B, bodies: HexapodBodies, R0, pose):
    """Centres of mass (13, 3) and orientations (13, 3, 3) of the moving bodies at ``pose``:
    [platform, chassis 1..6, shaft 1..6]."""
    R = xyz_to_matrix(pose[3:])
    p = pose[:3]
    b = p + B @ R.T
    d = b - A
    u = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    R_leg = jax.vmap(leg_rotation)(R0, u)
    com = jnp.concatenate([
        (p + R @ bodies.platform_com)[None],
        A + bodies.chassis_com * u,
        b - bodies.shaft_com * u,
    ])
    rot = jnp.concatenate([R[None], R_leg, R_leg])
    return com, rot


def _masses_and_inertias(bodies: HexapodBodies):
    ones = jnp.ones(6, bodies.chassis_mass.dtype)
    m = jnp.concatenate([bodies.platform_mass[None], bodies.chassis_mass * ones, bodies.shaft_mass * ones])
    I = jnp.concatenate([
        bodies.platform_inertia[None],
        jnp.broadcast_to(jnp.diag(bodies.chassis_inertia), (6, 3, 3)),
        jnp.broadcast_to(jnp.diag(bodies.shaft_inertia), (6, 3, 3)),
    ])
    return m, I


def energies(A, B, bodies: HexapodBodies, R0, pose, velocity, gravity: float = GRAVITY):
    """Kinetic and potential energy (J) of the mechanism at ``pose`` with pose rate ``velocity``."""
    (com, rot), (v, rot_dot) = jax.jvp(lambda x: body_states(A, B, bodies, R0, x), (pose,), (velocity,))
    m, I = _masses_and_inertias(bodies)
    # omega_hat = R' R^T (world axes); kinetic energy of rotation 0.5 w^T R I R^T w.
    W = rot_dot @ jnp.swapaxes(rot, -1, -2)
    omega = jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    omega_body = jnp.einsum("kji,kj->ki", rot, omega)
    T = 0.5 * jnp.sum(m * jnp.sum(v * v, -1)) + 0.5 * jnp.sum(omega_body * jnp.einsum("kij,kj->ki", I, omega_body))
    V = gravity * jnp.sum(m * com[:, 2])
    return T, V


def generalized_forces(B, pose, force, force_point):
    """Generalised force ``Q_ext`` (6,) of an external ``force`` (3,) N acting at ``force_point``
    (3,) of the platform frame: ``(d point / d x)^T force``."""
    point = lambda x: x[:3] + xyz_to_matrix(x[3:]) @ force_point
    _, vjp = jax.vjp(point, pose)
    return vjp(force)[0]


def _kane_generalized_forces(A, B, bodies, R0, pose, velocity, acceleration, gravity):
    """``M(x) x'' + C(x, x') x' + G(x)`` by Kane's method: body accelerations by nested forward
    derivatives of the body kinematics, projected with one reverse pass (virtual work)."""
    f = lambda y: body_states(A, B, bodies, R0, y)
    (state, rate), (_, second) = jax.jvp(lambda y: jax.jvp(f, (y,), (velocity,)), (pose,), (velocity,))
    _, direct = jax.jvp(f, (pose,), (acceleration,))
    _, project = jax.vjp(f, pose)
    (com, rot), (_, rot_dot) = state, rate
    acc, rot_ddot = second[0] + direct[0], second[1] + direct[1]
    rot_t = jnp.swapaxes(rot, -1, -2)
    W = rot_dot @ rot_t
    omega = jnp.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=-1)
    Wd = rot_ddot @ rot_t  # skew part is the angular acceleration
    alpha = 0.5 * jnp.stack([Wd[:, 2, 1] - Wd[:, 1, 2], Wd[:, 0, 2] - Wd[:, 2, 0],
                             Wd[:, 1, 0] - Wd[:, 0, 1]], axis=-1)
    m, I = _masses_and_inertias(bodies)
    I_world = rot @ I @ rot_t
    F = m[:, None] * (acc + jnp.array([0.0, 0.0, gravity], acc.dtype))
    M = jnp.einsum("kij,kj->ki", I_world, alpha) + jnp.cross(omega, jnp.einsum("kij,kj->ki", I_world, omega))
    # A torque M does virtual work M . dtheta with dR = S(dtheta) R; <0.5 S(M) R, dR> = M . dtheta.
    Mx = jnp.stack([jnp.zeros_like(M[:, 0]), -M[:, 2], M[:, 1], M[:, 2], jnp.zeros_like(M[:, 0]), -M[:, 0],
                    -M[:, 1], M[:, 0], jnp.zeros_like(M[:, 0])], axis=-1).reshape(-1, 3, 3)
    return project((F, 0.5 * Mx @ rot))[0]


def _lagrange_generalized_forces(A, B, bodies, R0, pose, velocity, acceleration, gravity):
    """``d/dt dL/dx' - dL/dx`` by automatic differentiation of the Lagrangian."""
    lagrangian = lambda x, xd: (lambda T, V: T - V)(*energies(A, B, bodies, R0, x, xd, gravity))
    momentum = jax.grad(lagrangian, argnums=1)
    _, dp_dt = jax.jvp(momentum, (pose, velocity), (velocity, acceleration))
    return dp_dt - jax.grad(lagrangian, argnums=0)(pose, velocity)


def inverse_dynamics_at(A, B, bodies: HexapodBodies, R0, pose, velocity, acceleration,
                        force=None, force_point=None, gravity: float = GRAVITY,
                        method: str = "newton_euler"):
    """Leg forces (6,) N at one sample of a pose trajectory (see :func:`inverse_dynamics`).

    ``method="lagrange"`` (reference) differentiates the Lagrangian; ``"kane"`` computes the
    same generalised forces by Kane's method (body accelerations and virtual work), a second,
    independently derived route to the same equations; ``"newton_euler"`` is the hand-derived
    closed form of :mod:`diffcell.hexapod.newton_euler` (the fast one). All three agree to
    round-off; tests check it.
    """
    if method == "newton_euler":
        f = jnp.zeros((1, 3), pose.dtype) if force is None else jnp.reshape(force, (1, 3))
        point = jnp.zeros(3, pose.dtype) if force_point is None else force_point
        motion = platform_motion(pose[None], velocity[None], acceleration[None])
        return leg_forces_and_lengths(A, B, bodies, R0, motion, f, point, gravity)[0][0]
    if method == "lagrange":
        Q = _lagrange_generalized_forces(A, B, bodies, R0, pose, velocity, acceleration, gravity)
    elif method == "kane":
        Q = _kane_generalized_forces(A, B, bodies, R0, pose, velocity, acceleration, gravity)
    else:
        raise ValueError(f"unknown inverse-dynamics method {method!r}: expected 'newton_euler', "
                         "'kane' or 'lagrange'")
    if force is not None:
        Q = Q - generalized_forces(B, pose, force, force_point)
    JA = analytic_jacobian(A, B, pose)
    return jnp.linalg.solve(JA.T, Q)


def inverse_dynamics(A, B, bodies: HexapodBodies, case: Case, home_pose=None,
                     gravity: float = GRAVITY, method: str = "newton_euler"):
    """Leg forces (T, 6) N needed to follow ``case`` (pose, rate, second rate, external force).

    Args:
      A, B: (6, 3) joints (m). bodies: :func:`diffcell.hexapod.bodies.hexapod_bodies`.
      case: :class:`diffcell.hexapod.cases.Case`.
      home_pose: (6,) pose that defines the legs' universal-joint home frames (default the
        SPEC's initial pose; it only affects the leg spin, i.e. results at the 1e-4 level).
      method: ``"lagrange"``, ``"kane"`` or ``"newton_euler"`` (see :func:`inverse_dynamics_at`).

    Returns:
      (T, 6) leg forces, positive pushing the platform away from the base.
    """
    home = jnp.asarray(INITIAL_POSE if home_pose is None else home_pose, A.dtype)
    R0 = leg_home_frames(A, B, home)
    step = lambda x, xd, xdd, f: inverse_dynamics_at(A, B, bodies, R0, x, xd, xdd, f,
                                                     case.force_point, gravity, method)
    return jax.vmap(step)(case.pose, case.velocity, case.acceleration, case.force)


def mechanical_power(A, B, bodies: HexapodBodies, R0, pose, velocity, acceleration,
                     gravity: float = GRAVITY):
    """``dE/dt`` (W): rate of change of kinetic plus potential energy along the motion."""
    E = lambda x, xd: (lambda T, V: T + V)(*energies(A, B, bodies, R0, x, xd, gravity))
    _, dE = jax.jvp(E, (pose, velocity), (velocity, acceleration))
    return dE
