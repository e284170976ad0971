"""Manipulability ellipsoids and transmission ratios (SPEC §1.3).

For a Jacobian ``J`` (m, n) the velocity ellipsoid ``v^T (J J^T)^-1 v = 1`` and the force
ellipsoid ``f^T (J J^T) f = 1`` share their principal axes (eigenvectors of ``J J^T``); their
semi-axes are ``sigma_i`` and ``1 / sigma_i`` with ``sigma_i^2`` the eigenvalues. Pass the
positional rows ``J[:3]`` for translational ellipsoids. Units follow ``J``: for a Jacobian in
m/rad, force semi-axes are in N per unit joint-torque norm (1/m).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = [
    "Ellipsoid",
    "velocity_ellipsoid",
    "force_ellipsoid",
    "force_transmission_ratio",
    "velocity_transmission_ratio",
]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Ellipsoid:
    """Principal semi-axes ``lengths`` (m,) sorted descending, ``axes`` (m, m) as columns."""

    lengths: jax.Array
    axes: jax.Array

    @property
    def major_axis(self) -> jax.Array:
        """Unit direction (m,) of the longest semi-axis (sign arbitrary)."""
        return self.axes[:, 0]


def _eig_JJt(J):
    eigval, eigvec = jnp.linalg.eigh(J @ J.T)  # ascending
    return jnp.clip(eigval, 0.0, None), eigvec


def velocity_ellipsoid(J) -> Ellipsoid:
    """Velocity manipulability ellipsoid of ``J`` (m, n): semi-axes ``sigma_i`` (descending)."""
    eigval, eigvec = _eig_JJt(J)
    return Ellipsoid(lengths=jnp.sqrt(eigval)[::-1], axes=eigvec[:, ::-1])


def force_ellipsoid(J, eps: float = 1e-12) -> Ellipsoid:
    """Force manipulability ellipsoid of ``J`` (m, n): semi-axes ``1/sigma_i`` (descending).

    Along a singular direction the force capability is unbounded; ``eps`` caps the semi-axis at
    ``1/sqrt(eps)`` instead of returning ``inf``.
    """
    eigval, eigvec = _eig_JJt(J)  # smallest sigma first -> longest force semi-axis first
    return Ellipsoid(lengths=1.0 / jnp.sqrt(eigval + eps), axes=eigvec)


def force_transmission_ratio(J, direction) -> jax.Array:
    """``beta(a) = (a^T J J^T a)^-1/2``: force along unit ``direction`` per unit torque norm.

    Args:
      J: (m, n) Jacobian, typically the positional rows (3, n) in m/rad.
      direction: (m,) direction; it is normalised here.
    """
    a = direction / jnp.linalg.norm(direction)
    return 1.0 / jnp.sqrt(a @ (J @ (J.T @ a)))


def velocity_transmission_ratio(J, direction, damping: float = 0.0) -> jax.Array:
    """``alpha(a) = (a^T (J J^T)^-1 a)^-1/2``: speed along unit ``direction`` per unit rate norm."""
    a = direction / jnp.linalg.norm(direction)
    M = J @ J.T + damping * jnp.eye(J.shape[0], dtype=J.dtype)
    return 1.0 / jnp.sqrt(a @ jnp.linalg.solve(M, a))
