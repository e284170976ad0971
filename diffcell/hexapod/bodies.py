"""Rigid bodies of a hexapod and their mass properties (SPEC §2), shared by the analytic
inverse dynamics and the MJX models (one source of truth).

All bodies are solid aluminium (2700 kg/m^3, *assumed* by the SPEC):

* base plate: square cuboid enclosing the base joint circle (side = 2 x largest base joint
  radius), 20 mm thick, top face at z = 0 of the base frame (welded to the ground);
* top plate: square cuboid enclosing the top joint circle, 15 mm thick, centred on the platform
  frame origin (the platform frame sits at the plate's centre of mass);
* per leg a chassis, a 0.40 m x 40 mm dia. cylinder starting at ``a_i`` along the leg (centre of
  mass 0.20 m from ``a_i``), and a shaft, a 0.35 m x 25 mm dia. cylinder ending at ``b_i`` (centre
  of mass 0.175 m from ``b_i``);
* the work-object of the case studies: a 50 kg box, 0.25 x 0.25 x 0.185 m (*assumed*), resting on
  the top plate so that its centre of mass is 0.10 m above the platform frame.

Leg frames: each leg body has its z axis along the leg ``u_i = (b_i - a_i) / l_i``. The universal
joint at ``a_i`` is two hinges, about the x axis of the leg's *home frame* ``R0_i`` and then the
rotated y axis, so that the leg orientation is ``R0_i Rx(t1) Ry(t2)`` (the same order MuJoCo
applies two hinges of one body). ``R0_i`` puts z along the leg at the home pose and x horizontal.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from diffcell.spatial import rotx, roty, safe_norm, xyz_to_matrix

__all__ = [
    "ALUMINIUM_DENSITY",
    "Payload",
    "WORKOBJECT",
    "NO_PAYLOAD",
    "HexapodBodies",
    "hexapod_bodies",
    "box_inertia",
    "cylinder_inertia",
    "leg_home_frames",
    "universal_joint_angles",
    "leg_rotation",
]

ALUMINIUM_DENSITY = 2700.0  # kg/m^3
BASE_PLATE_THICKNESS = 0.020  # m
TOP_PLATE_THICKNESS = 0.015  # m
CHASSIS_LENGTH, CHASSIS_RADIUS, CHASSIS_COM = 0.40, 0.020, 0.20  # m, from a_i
SHAFT_LENGTH, SHAFT_RADIUS, SHAFT_COM = 0.35, 0.0125, 0.175  # m, from b_i


def box_inertia(mass, size):
    """Inertia (3, 3) of a solid box of ``size`` (3,) m about its centre, box axes."""
    x, y, z = size[0], size[1], size[2]
    return jnp.diag(jnp.stack([y * y + z * z, x * x + z * z, x * x + y * y])) * mass / 12.0


def cylinder_inertia(mass, radius, length):
    """Principal inertia (3,) of a solid cylinder about its centre, axis along z."""
    transverse = mass * (3 * radius**2 + length**2) / 12.0
    return jnp.stack([transverse, transverse, 0.5 * mass * radius**2])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Payload:
    """A box welded to the top plate: mass (kg), size (3,) m, centre of mass (3,) in the platform
    frame (m)."""

    mass: float | jax.Array = 50.0
    size: tuple | jax.Array = (0.25, 0.25, 0.185)
    com: tuple | jax.Array = (0.0, 0.0, 0.10)


WORKOBJECT = Payload()
NO_PAYLOAD = Payload(mass=0.0, size=(0.0, 0.0, 0.0), com=(0.0, 0.0, 0.0))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class HexapodBodies:
    """Mass properties of one design (SI). Inertias are about each body's centre of mass.

    Attributes:
      base_size, top_size: (3,) plate boxes; base plate centre at (0, 0, -thickness/2).
      top_mass: () top plate mass; top_inertia: (3, 3) platform-frame axes.
      payload_mass, payload_inertia (3, 3), payload_com (3,): the welded work-object.
      chassis_mass, chassis_inertia (3,) leg-frame principal; chassis_com: distance from a_i.
      shaft_mass, shaft_inertia (3,); shaft_com: distance from b_i.
    """

    base_size: jax.Array
    top_size: jax.Array
    top_mass: jax.Array
    top_inertia: jax.Array
    payload_mass: jax.Array
    payload_inertia: jax.Array
    payload_com: jax.Array
    payload_size: jax.Array
    chassis_mass: jax.Array
    chassis_inertia: jax.Array
    chassis_com: jax.Array
    shaft_mass: jax.Array
    shaft_inertia: jax.Array
    shaft_com: jax.Array

    @property
    def platform_mass(self):
        """Top plate plus payload (kg)."""
        return self.top_mass + self.payload_mass

    @property
    def platform_com(self):
        """(3,) centre of mass of top plate plus payload in the platform frame (m)."""
        return self.payload_mass * self.payload_com / jnp.maximum(self.platform_mass, 1e-12)

    @property
    def platform_inertia(self):
        """(3, 3) inertia of top plate plus payload about their joint centre of mass."""
        c = self.platform_com
        d_top = -c
        d_pay = self.payload_com - c

        def shift(m, d):
            return m * (jnp.dot(d, d) * jnp.eye(3) - jnp.outer(d, d))

        return self.top_inertia + shift(self.top_mass, d_top) + self.payload_inertia + shift(self.payload_mass, d_pay)


def hexapod_bodies(A, B, payload: Payload = WORKOBJECT) -> HexapodBodies:
    """Mass properties of the design with joints ``A``, ``B`` (6, 3) carrying ``payload``."""
    rho = ALUMINIUM_DENSITY
    base_side = 2.0 * jnp.max(safe_norm(A[:, :2]))
    top_side = 2.0 * jnp.max(safe_norm(B[:, :2]))
    base_size = jnp.stack([base_side, base_side, jnp.asarray(BASE_PLATE_THICKNESS, base_side.dtype)])
    top_size = jnp.stack([top_side, top_side, jnp.asarray(TOP_PLATE_THICKNESS, top_side.dtype)])
    top_mass = rho * jnp.prod(top_size)
    m_ch = rho * jnp.pi * CHASSIS_RADIUS**2 * CHASSIS_LENGTH
    m_sh = rho * jnp.pi * SHAFT_RADIUS**2 * SHAFT_LENGTH
    dt = base_side.dtype
    p_size = jnp.asarray(payload.size, dt)
    p_mass = jnp.asarray(payload.mass, dt)
    return HexapodBodies(
        base_size=base_size,
        top_size=top_size,
        top_mass=top_mass,
        top_inertia=box_inertia(top_mass, top_size),
        payload_mass=p_mass,
        payload_inertia=box_inertia(p_mass, p_size),
        payload_com=jnp.asarray(payload.com, dt),
        payload_size=p_size,
        chassis_mass=jnp.asarray(m_ch, dt),
        chassis_inertia=cylinder_inertia(jnp.asarray(m_ch, dt), CHASSIS_RADIUS, CHASSIS_LENGTH),
        chassis_com=jnp.asarray(CHASSIS_COM, dt),
        shaft_mass=jnp.asarray(m_sh, dt),
        shaft_inertia=cylinder_inertia(jnp.asarray(m_sh, dt), SHAFT_RADIUS, SHAFT_LENGTH),
        shaft_com=jnp.asarray(SHAFT_COM, dt),
    )


def _leg_directions(A, B, pose):
    R = xyz_to_matrix(pose[3:])
    b = pose[:3] + B @ R.T
    d = b - A
    return d / jnp.linalg.norm(d, axis=-1, keepdims=True)


def leg_home_frames(A, B, home_pose):
    """(6, 3, 3) home frames of the legs: z along the leg at ``home_pose`` (6,), x horizontal."""
    u = _leg_directions(A, B, home_pose)
    ez = jnp.array([0.0, 0.0, 1.0], dtype=u.dtype)
    x = jnp.cross(ez, u)
    x = jnp.where(jnp.linalg.norm(x, axis=-1, keepdims=True) > 1e-9, x, jnp.array([1.0, 0.0, 0.0], u.dtype))
    x = x / jnp.linalg.norm(x, axis=-1, keepdims=True)
    y = jnp.cross(u, x)
    return jnp.stack([x, y, u], axis=-1)


def universal_joint_angles(R0, u):
    """Hinge angles (t1, t2) with ``R0 Rx(t1) Ry(t2) e_z = u``; R0 (3, 3), u (3,) unit."""
    w = R0.T @ u  # = (sin t2, -sin t1 cos t2, cos t1 cos t2)
    t2 = jnp.arcsin(jnp.clip(w[0], -1.0, 1.0))
    t1 = jnp.arctan2(-w[1], w[2])
    return t1, t2


def leg_rotation(R0, u):
    """Leg orientation (3, 3) ``R0 Rx(t1) Ry(t2)`` for leg direction ``u`` through the U joint."""
    t1, t2 = universal_joint_angles(R0, u)
    return R0 @ rotx(t1) @ roty(t2)
