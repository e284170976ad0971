"""Hexapod inverse kinematics, Jacobians and statics (SPEC §2).

Pose ``x = [x, y, z, phi, theta, psi]`` (m, rad) of the platform frame, ``R = Rx(phi) Ry(theta)
Rz(psi)``. ``A`` (6, 3): base joints (base frame); ``B`` (6, 3): top joints (platform frame).

Sign convention: a leg force ``tau_i > 0`` pushes the platform away from the base along
``u_i = (b_i - a_i) / l_i``; equilibrium under an external wrench ``[f, m]`` (N, N·m, base axes,
moment about the platform-frame origin) reads ``sum tau_i u_i + f = 0`` and
``sum (R b~_i) x tau_i u_i + m = 0``, so a weight gives positive (compressive) leg forces.
"""

from __future__ import annotations

import jax.numpy as jnp

from diffcell.spatial import xyz_rate_matrix, xyz_to_matrix

__all__ = [
    "platform_joints",
    "leg_vectors",
    "leg_lengths",
    "leg_directions",
    "jacobian",
    "analytic_jacobian",
    "statics",
    "inverse_condition_number",
]


def platform_joints(B, pose):
    """Top joint centres in the base frame, ``b_i = p + R b~_i``: (6, 3) m."""
    R = xyz_to_matrix(pose[3:])
    return pose[:3] + B @ R.T


def leg_vectors(A, B, pose):
    """Leg vectors ``b_i - a_i`` (6, 3) m."""
    return platform_joints(B, pose) - A


def leg_lengths(A, B, pose):
    """Leg lengths ``l_i = ||b_i - a_i||``: (6,) m."""
    return jnp.linalg.norm(leg_vectors(A, B, pose), axis=-1)


def leg_directions(A, B, pose):
    """Unit leg directions ``u_i`` (6, 3)."""
    d = leg_vectors(A, B, pose)
    return d / jnp.linalg.norm(d, axis=-1, keepdims=True)


def jacobian(A, B, pose):
    """Geometric Jacobian ``J`` (6, 6): ``l' = J [v; omega]`` (v, omega in base axes).

    Row i is ``[u_i^T, ((R b~_i) x u_i)^T]``.
    """
    R = xyz_to_matrix(pose[3:])
    rb = B @ R.T
    u = leg_directions(A, B, pose)
    return jnp.concatenate([u, jnp.cross(rb, u)], axis=-1)


def analytic_jacobian(A, B, pose):
    """Analytic Jacobian ``J_A = dl/dx`` (6, 6) for the XYZ-Euler pose: ``J_A = J T_A`` with
    ``T_A = blockdiag(I, T(x))`` (SPEC §2: ``J = J_A T_A^-1``)."""
    J = jacobian(A, B, pose)
    T = xyz_rate_matrix(pose[3:])
    return jnp.concatenate([J[:, :3], J[:, 3:] @ T], axis=-1)


def statics(A, B, pose, wrench):
    """Leg forces (6,) N balancing an external ``wrench`` (6,) ``[f, m]`` on the platform.

    Solves ``J^T tau = -wrench`` (see the module's sign convention). At a singular pose the
    result is non-finite or huge: check :func:`inverse_condition_number` first.
    """
    J = jacobian(A, B, pose)
    return jnp.linalg.solve(J.T, -wrench)


def inverse_condition_number(A, B, pose):
    """``sigma_min / sigma_max`` of the geometric Jacobian: 0 at a singularity, <= 1."""
    s = jnp.linalg.svd(jacobian(A, B, pose), compute_uv=False)
    return s[-1] / s[0]
