"""Rotations, homogeneous transforms, Euler angles and robust pseudo-inverses.

Conventions (SPEC §0): standard DH, ZYZ Euler angles for serial-robot orientation,
XYZ Euler angles ``R = Rx(phi) Ry(theta) Rz(psi)`` for hexapod poses, ``skew(r) @ v = r x v``.
All functions are pure, accept leading batch dimensions only through ``jax.vmap`` and are
``jit``/``grad`` friendly.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "rotx",
    "roty",
    "rotz",
    "skew",
    "homogeneous",
    "translation",
    "invert_transform",
    "zyz_to_matrix",
    "matrix_to_zyz",
    "zyz_rate_matrix",
    "xyz_to_matrix",
    "xyz_rate_matrix",
    "damped_pinv",
    "safe_norm",
    "wrap_angle",
]


def rotx(angle):
    """Rotation about x by ``angle`` (rad) -> (3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def roty(angle):
    """Rotation about y by ``angle`` (rad) -> (3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, z, s], [z, o, z], [-s, z, c]])


def rotz(angle):
    """Rotation about z by ``angle`` (rad) -> (3, 3)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def skew(r):
    """Skew matrix ``S(r)`` with ``S(r) @ v == cross(r, v)``; r (3,) -> (3, 3)."""
    r = jnp.asarray(r)
    z = jnp.zeros_like(r[0])
    return jnp.array([[z, -r[2], r[1]], [r[2], z, -r[0]], [-r[1], r[0], z]])


def homogeneous(rotation=None, position=None):
    """4x4 transform from a (3, 3) rotation and a (3,) position (m); either may be omitted."""
    rotation = jnp.eye(3) if rotation is None else jnp.asarray(rotation)
    position = jnp.zeros(3, rotation.dtype) if position is None else jnp.asarray(position)
    top = jnp.concatenate([rotation, position[:, None]], axis=1)
    bottom = jnp.array([[0.0, 0.0, 0.0, 1.0]], dtype=top.dtype)
    return jnp.concatenate([top, bottom], axis=0)


def translation(x, y, z):
    """Pure translation (m) as a 4x4 transform."""
    return homogeneous(None, jnp.array([x, y, z], dtype=float))


def invert_transform(T):
    """Inverse of a rigid 4x4 transform (uses R^T, exact)."""
    R, p = T[:3, :3], T[:3, 3]
    return homogeneous(R.T, -R.T @ p)


def safe_norm(v, axis=-1, eps=1e-30):
    """Euclidean norm whose gradient is finite (zero) at v = 0."""
    sq = jnp.sum(v * v, axis=axis)
    safe = jnp.where(sq > eps, sq, 1.0)
    return jnp.where(sq > eps, jnp.sqrt(safe), 0.0)


def wrap_angle(angle):
    """Wrap angles (rad) into [-pi, pi)."""
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def zyz_to_matrix(angles):
    """ZYZ Euler angles ``(phi, theta, psi)`` (rad) -> ``Rz(phi) Ry(theta) Rz(psi)``."""
    phi, theta, psi = angles[0], angles[1], angles[2]
    return rotz(phi) @ roty(theta) @ rotz(psi)


def matrix_to_zyz(R):
    """Rotation matrix -> ZYZ angles ``(phi, theta, psi)`` with theta in [0, pi].

    At the representation singularity (sin theta = 0) phi is returned as 0 (psi absorbs the
    rotation); the gradient stays finite there thanks to :func:`safe_norm`.
    """
    s_theta = safe_norm(jnp.array([R[0, 2], R[1, 2]]))
    theta = jnp.arctan2(s_theta, R[2, 2])
    regular = s_theta > 1e-9
    phi = jnp.where(regular, jnp.arctan2(R[1, 2], jnp.where(regular, R[0, 2], 1.0)), 0.0)
    psi_regular = jnp.arctan2(R[2, 1], -R[2, 0])
    psi_singular = jnp.arctan2(R[1, 0], R[0, 0]) * jnp.sign(R[2, 2])
    psi = jnp.where(regular, psi_regular, psi_singular)
    return jnp.stack([phi, theta, psi])


def zyz_rate_matrix(angles):
    """``T(phi_e)`` mapping ZYZ angle rates to angular velocity (SPEC §0); (3,) -> (3, 3)."""
    phi, theta = angles[0], angles[1]
    z = jnp.zeros_like(phi)
    o = jnp.ones_like(phi)
    return jnp.array(
        [
            [z, -jnp.sin(phi), jnp.cos(phi) * jnp.sin(theta)],
            [z, jnp.cos(phi), jnp.sin(phi) * jnp.sin(theta)],
            [o, z, jnp.cos(theta)],
        ]
    )


def xyz_to_matrix(angles):
    """XYZ Euler angles ``(phi, theta, psi)`` (rad) -> ``Rx(phi) Ry(theta) Rz(psi)``."""
    return rotx(angles[0]) @ roty(angles[1]) @ rotz(angles[2])


def xyz_rate_matrix(angles):
    """``T(x)`` mapping XYZ angle rates to angular velocity (SPEC §0); (3,) -> (3, 3)."""
    phi, theta = angles[0], angles[1]
    z = jnp.zeros_like(phi)
    o = jnp.ones_like(phi)
    return jnp.array(
        [
            [o, z, jnp.sin(theta)],
            [z, jnp.cos(phi), -jnp.sin(phi) * jnp.cos(theta)],
            [z, jnp.sin(phi), jnp.cos(phi) * jnp.cos(theta)],
        ]
    )


def damped_pinv(J, damping=1e-3, threshold=1e-2):
    """Singularity-robust (damped least-squares) pseudo-inverse of ``J`` (m, n) -> (n, m).

    Uses the SVD with Chiaverini's variable damping: far from singularities (smallest singular
    value above ``threshold``) it is the exact Moore-Penrose inverse; closer, the damping grows
    smoothly to ``damping`` so that joint rates stay bounded. Written by hand because neither
    numpy nor scipy offer a damped inverse that is also traceable by JAX.
    """
    U, s, Vt = jnp.linalg.svd(J, full_matrices=False)
    s_min = s[-1]
    lam2 = jnp.where(s_min < threshold, damping**2 * (1.0 - (s_min / threshold) ** 2), 0.0)
    keep = s > 1e-10 * s[0]
    inv_s = jnp.where(keep, s / jnp.where(keep, s * s + lam2, 1.0), 0.0)
    return (Vt.T * inv_s) @ U.T
